"""Score a run against by-eye labels of real clips: ``h2a score OUT --labels LABELS [--json FILE]``.

(``h2a score OUT --videos CLIPS`` grades synthetic clips against their gt.json: :mod:`scoring`.)

The labels file (JSON, ``"format": "h2a-labels/1"``)::

    {
      "format": "h2a-labels/1",
      "root": "../shared/realdata",
      "clips": {
        "videos/sam2/03_blocks.mp4": {
          "kind": "grasp", "fps": 29.97, "frames": 292,
          "events": [
            {"contact_window": [41, 47], "hand": "right", "box_frame": 30, "box": [412, 250, 470, 300],
             "object": "wooden block", "note": "..."}
          ]
        },
        "videos/hrt1/task_26_crackerbox.mp4": {"kind": "no-event", "events": [], "note": "hold from f0"}
      }
    }

- ``root`` (optional, default ``"."``): the folder the clip keys are relative to; a relative root is
  relative to the labels file's own directory (not to the working directory). The scorer matches
  rows by the keys alone (below); the resolved root is reported for reference.
- ``clips``: one entry per labelled clip, keyed by its path relative to ``root`` (``/``-separated,
  no ``..``, not absolute).
  - ``kind``: ``grasp`` (the clip has the contact events listed) or ``no-event`` (no grasp in the
    clip: every sample on it is false; ``events`` must be empty).
  - ``fps``, ``frames`` (optional): the clip's rate and length; with ``frames``, windows and box
    frames must lie in ``[0, frames)``.
  - ``events``: the grasps, each with
    - ``contact_window`` ``[first, last]``: the frames (inclusive, 0-based) in which the hand's
      contact with the object starts, as judged by eye;
    - ``hand``: ``left``, ``right`` or ``any`` (either hand is right);
    - ``box`` ``[x0, y0, x1, y1]`` (optional): the object's box in clip pixels at ``box_frame``
      (a frame before the hand reached it); ``contact_uv`` (pixels of I_p, which is a frame of the
      clip at the clip's size) must lie inside it;
    - ``object``, ``note`` (optional): free text.
  - ``note`` (optional): free text.
  Any other key is an error (it catches typos such as ``"hnad"``).

A dataset row (``OUT/dataset/*.parquet``) belongs to a labelled clip when its ``clip_uri``
(normalised: ``\\`` -> ``/``, ``.`` and duplicate ``/`` removed, an s3/http URI's query dropped)
equals the key or ends with ``/`` + the key; when several keys match, the longest wins. The same
rule assigns the rejects of ``OUT/report.json`` (``rejected``) to clips.

Scoring, per labelled clip: the clip's rows are matched one to one to its events. A row can match
an event when its ``contact_frame`` lies in ``contact_window`` widened by ``frame_tolerance``
frames on each side and its ``hand_side`` agrees with ``hand`` (``any`` agrees with both). The
matching is a maximum-weight assignment (``scipy.optimize.linear_sum_assignment``) with weights
chosen so that it maximises, in this order: the number of matched pairs, the number of matched
pairs whose point is in the event's box, then minimises the summed distance to the windows and to
their centres. (A greedy pass is optimal for points and intervals alone, but the hand constraint
and the box preference break the interval structure, hence the assignment.)

- An event is **found** when its matched row's ``contact_uv`` lies in its box widened by
  ``box_margin`` px (bounds inclusive); an event without a box is found when it has a matched row.
- true samples: rows matched to an event with the point in its box (or to an event without one);
  false samples: all other rows of the clip (no event matches, its event went to a better row, or
  the point is outside the box; every row of a ``no-event`` clip). precision = true / samples
  (null without samples), recall = found / events (null without events).
- frame errors over the matched rows: to the window (frames from ``contact_frame`` to the nearer end
  of the un-widened window, 0 inside) and to the window's centre; median and max.
- point_in_box_rate: of the matched rows whose event has a box, those with the point inside.
- ``samples_on_no_event_clips``: the rows on ``no-event`` clips (all false; they are also counted in
  the overall ``false_samples``).
- ``rejects`` per clip: the stage and reason of each reject of ``OUT/report.json`` on that clip
  (why an event may have been missed); ``unlabelled_rows``: rows of clips that have no label
  (``unlabelled_clips`` lists them); ``clips_not_in_run``: labelled clips with neither a row nor a
  reject in the run.
- ``by_confidence`` (when any row has a ``confidence``): for each threshold, the figures of the
  rows with ``confidence >= threshold`` (compared in float32, the column's type; a row without a
  confidence counts as 0), matched afresh. Null when no row has one (runs before the column).
"""
from __future__ import annotations

import json
import math
import os
import posixpath
import re
from collections import Counter, defaultdict
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from human2afford.scoring import load_dataset_rows

LABELS_FORMAT = "h2a-labels/1"
CONFIDENCE_THRESHOLDS = (0.0, 0.3, 0.5, 0.7, 0.9)


class LabelScoreError(ValueError):
    """A labels file that cannot be read or has the wrong format, or a missing run folder (a usage
    error: ``h2a`` exits 2 with this one-line message)."""


class LabelEvent(BaseModel):
    """One labelled contact event of a clip."""
    model_config = ConfigDict(extra="forbid")

    contact_window: tuple[int, int] = Field(description="[first, last] frame (inclusive) of the start of contact")
    hand: Literal["left", "right", "any"]
    box_frame: int | None = Field(None, ge=0, description="the frame the box was drawn in")
    box: tuple[float, float, float, float] | None = Field(None, description="[x0, y0, x1, y1] clip pixels")
    object: str | None = None
    note: str | None = None

    @field_validator("contact_window")
    @classmethod
    def _window(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] < 0 or v[1] < v[0]:
            raise ValueError(f"must be [first, last] with 0 <= first <= last, not {list(v)}")
        return v

    @field_validator("box")
    @classmethod
    def _box(cls, v):
        if v is not None and not (all(math.isfinite(x) for x in v) and v[0] <= v[2] and v[1] <= v[3]):
            raise ValueError(f"must be [x0, y0, x1, y1] with x0 <= x1 and y0 <= y1, not {list(v)}")
        return v


class LabelClip(BaseModel):
    """The labels of one clip."""
    model_config = ConfigDict(extra="forbid")

    kind: Literal["grasp", "no-event"]
    fps: float | None = Field(None, gt=0)
    frames: int | None = Field(None, ge=0)
    events: list[LabelEvent] = Field(default_factory=list)
    note: str | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "LabelClip":
        if self.kind == "no-event" and self.events:
            raise ValueError("a no-event clip has no events")
        if self.frames is not None:
            for i, ev in enumerate(self.events):
                last = max(ev.contact_window[1], ev.box_frame if ev.box_frame is not None else -1)
                if last >= self.frames:
                    raise ValueError(f"event {i}: frame {last} is past the clip's {self.frames} frames")
        return self


class Labels(BaseModel):
    """A labels file (``h2a-labels/1``)."""
    model_config = ConfigDict(extra="forbid")

    format: Literal["h2a-labels/1"]
    root: str = "."
    labelled_by: str | None = None  # who labelled, and how (free text)
    clips: dict[str, LabelClip]

    @field_validator("clips")
    @classmethod
    def _keys(cls, clips: dict[str, LabelClip]) -> dict[str, LabelClip]:
        out: dict[str, LabelClip] = {}
        for key, clip in clips.items():
            norm = normalise_uri(key)
            if not key.strip() or norm in (".", "..") or norm.startswith(("/", "../")) or "://" in norm \
                    or re.match(r"^[A-Za-z]:/", norm):
                raise ValueError(f"clip key {key!r} must be a path relative to root")
            if norm in out:
                raise ValueError(f"clip key {key!r} is given twice")
            out[norm] = clip
        return out


def normalise_uri(uri: str) -> str:
    """'s3://B/a//b/./c.mp4?x=1' -> 's3://B/a/b/c.mp4'; 'C:\\\\v\\\\c.mp4' -> 'C:/v/c.mp4';
    'videos/x/' -> 'videos/x'."""
    s = str(uri).replace("\\", "/")
    m = re.match(r"^([A-Za-z][A-Za-z0-9+.-]*://)(.*)$", s)
    scheme, path = (m.group(1).lower(), re.split(r"[?#]", m.group(2))[0]) if m else ("", s)
    return scheme + (posixpath.normpath(path) if path else "")


def clip_key(uri: str, keys: list[str]) -> str | None:
    """The labelled clip that ``uri`` is (``keys`` normalised, longest first), or None."""
    u = normalise_uri(uri)
    return next((k for k in keys if u == k or u.endswith("/" + k)), None)


def load_labels(path: str | Path) -> tuple[Labels, Path]:
    """The labels and their resolved root; :class:`LabelScoreError` for any problem, one line."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise LabelScoreError(f"labels {path}: cannot read ({type(e).__name__}: {_one_line(e.strerror or e)})") from None
    try:
        data = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LabelScoreError(f"labels {path}: cannot read JSON ({type(e).__name__}: {_one_line(e)})") from None
    try:
        labels = Labels.model_validate(data)
    except ValidationError as e:
        errs = e.errors()
        err = errs[0]
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
        raise LabelScoreError(f"labels {path}: not {LABELS_FORMAT}: {where}: {_one_line(err['msg'])}{more}") from None
    root = Path(labels.root)
    if not root.is_absolute():
        root = path.parent / root
    return labels, Path(os.path.normpath(root.absolute()))


def _one_line(text) -> str:
    return " ".join(str(text).split())[:300]


# ----------------------------------------------------------------------------------- rows


def _num(v) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _row(r: dict) -> dict:
    """The fields the scorer reads, cleaned: missing or NaN values are None."""
    frame = _num(r.get("contact_frame"))
    uv = r.get("contact_uv")
    uv = [_num(x) for x in uv] if isinstance(uv, (list, tuple)) and len(uv) == 2 else None
    conf = _num(r.get("confidence"))
    return {"sample_id": r.get("sample_id"), "clip_uri": r.get("clip_uri"),
            "contact_frame": None if frame is None else int(frame),
            "hand_side": r.get("hand_side"),
            "contact_uv": None if uv is None or None in uv else uv,
            "confidence": conf}


def _hand_ok(label: str, side) -> bool:
    return label == "any" or label == side


def _window_err(frame: int, window) -> int:
    return max(window[0] - frame, 0, frame - window[1])


def _in_box(uv, box, margin: float) -> bool:
    if uv is None:
        return False
    x0, y0, x1, y1 = box
    return x0 - margin <= uv[0] <= x1 + margin and y0 - margin <= uv[1] <= y1 + margin


def match_rows(rows: list[dict], events: list[LabelEvent], frame_tolerance: int = 0,
               box_margin: float = 0.0) -> dict[int, int]:
    """{row index: event index}: the one-to-one matching of the module doc (rows as :func:`_row`)."""
    pairs = {}
    for i, r in enumerate(rows):
        if r["contact_frame"] is None:
            continue
        f = r["contact_frame"]
        for j, ev in enumerate(events):
            if _window_err(f, ev.contact_window) <= frame_tolerance and _hand_ok(ev.hand, r["hand_side"]):
                ok = ev.box is None or _in_box(r["contact_uv"], ev.box, box_margin)
                pairs[i, j] = (ok, _window_err(f, ev.contact_window), abs(2 * f - sum(ev.contact_window)))
    if not pairs:
        return {}
    from scipy.optimize import linear_sum_assignment

    # integer weights, lexicographic: matches > points in box > distance to window > to centre
    k = min(len(rows), len(events))
    c = max(p[2] for p in pairs.values()) + 1
    w_win = k * c
    w_ok = k * (frame_tolerance * w_win + c)
    w_match = (k + 1) * w_ok
    weights = np.zeros((len(rows), len(events)))
    for (i, j), (ok, dw, dc) in pairs.items():
        weights[i, j] = w_match + ok * w_ok - dw * w_win - dc
    ri, ci = linear_sum_assignment(weights, maximize=True)
    return {int(i): int(j) for i, j in zip(ri, ci) if (int(i), int(j)) in pairs}


# ------------------------------------------------------------------------------- scoring


def _median(vals) -> float | None:
    return float(np.median(vals)) if vals else None


def _max(vals) -> float | None:
    return float(max(vals)) if vals else None


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None


def _why_missed(ev: LabelEvent, rows: list[dict], tol: int, has_rejects: bool) -> str:
    near = [r for r in rows if r["contact_frame"] is not None]
    if not near:
        return "no sample" + (" (see the rejects)" if has_rejects else "")
    in_window = [r for r in near if _window_err(r["contact_frame"], ev.contact_window) <= tol]
    if in_window and not any(_hand_ok(ev.hand, r["hand_side"]) for r in in_window):
        return f"the sample in the window is the {in_window[0]['hand_side']} hand's"
    if in_window:
        return "its sample went to another event"
    best = min(near, key=lambda r: _window_err(r["contact_frame"], ev.contact_window))
    return f"nearest sample at frame {best['contact_frame']}"


def _score_clip(key: str, clip: LabelClip, rows: list[dict], tol: int, margin: float,
                rejects: list[dict]) -> dict:
    rows = sorted(rows, key=lambda r: (r["contact_frame"] is None, r["contact_frame"] or 0, str(r["sample_id"])))
    matched = match_rows(rows, clip.events, tol, margin)
    by_event = {j: i for i, j in matched.items()}
    row_details, win_errs, ctr_errs, boxed, in_box = [], [], [], 0, 0
    for i, r in enumerate(rows):
        j = matched.get(i)
        d = {**r, "event": j, "in_box": None, "true": False, "why": None}
        if j is None:
            if clip.kind == "no-event":
                d["why"] = "no-event clip"
            elif r["contact_frame"] is None:
                d["why"] = "no contact_frame"
            elif any(_window_err(r["contact_frame"], ev.contact_window) <= tol and _hand_ok(ev.hand, r["hand_side"])
                     for ev in clip.events):
                d["why"] = "its event went to a better sample"
            elif any(_window_err(r["contact_frame"], ev.contact_window) <= tol for ev in clip.events):
                d["why"] = f"wrong hand ({r['hand_side']})"
            else:
                d["why"] = f"contact frame {r['contact_frame']} in no event's window"
        else:
            ev = clip.events[j]
            f = r["contact_frame"]
            win_errs.append(_window_err(f, ev.contact_window))
            ctr_errs.append(abs(f - sum(ev.contact_window) / 2))
            if ev.box is not None:
                d["in_box"] = _in_box(r["contact_uv"], ev.box, margin)
                boxed += 1
                in_box += d["in_box"]
            d["true"] = ev.box is None or d["in_box"]
            if not d["true"]:
                d["why"] = "no contact_uv" if r["contact_uv"] is None else "point outside the box"
        row_details.append(d)
    events = []
    for j, ev in enumerate(clip.events):
        i = by_event.get(j)
        r = row_details[i] if i is not None else None
        e = {"index": j, "contact_window": list(ev.contact_window), "hand": ev.hand, "object": ev.object,
             "box": None if ev.box is None else list(ev.box), "found": bool(r and r["true"]),
             "sample_id": r and r["sample_id"], "contact_frame": r and r["contact_frame"],
             "contact_uv": r and r["contact_uv"], "in_box": r and r["in_box"], "why": None}
        if r is None:
            e["why"] = _why_missed(ev, rows, tol, bool(rejects))
        elif not r["true"]:
            e["why"] = r["why"]
        events.append(e)
    true = sum(d["true"] for d in row_details)
    found = sum(e["found"] for e in events)
    return {"clip": key, "kind": clip.kind, "in_run": bool(rows or rejects),
            "events": len(clip.events), "found": found, "recall": _ratio(found, len(clip.events)),
            "samples": len(rows), "true_samples": true, "false_samples": len(rows) - true,
            "precision": _ratio(true, len(rows)), "matched_samples": len(matched),
            "frame_err_window_median": _median(win_errs), "frame_err_window_max": _max(win_errs),
            "frame_err_center_median": _median(ctr_errs), "frame_err_center_max": _max(ctr_errs),
            "point_in_box_rate": _ratio(in_box, boxed),
            "rejects": [{"clip_uri": x.get("clip_uri"), "stage": x.get("stage"), "reason": x.get("reason")}
                        for x in rejects],
            "event_details": events, "rows": row_details,
            "_errs": (win_errs, ctr_errs, boxed, in_box)}


def _totals(details: list[dict]) -> dict:
    win = [e for d in details for e in d["_errs"][0]]
    ctr = [e for d in details for e in d["_errs"][1]]
    boxed = sum(d["_errs"][2] for d in details)
    in_box = sum(d["_errs"][3] for d in details)
    events, found = sum(d["events"] for d in details), sum(d["found"] for d in details)
    samples, true = sum(d["samples"] for d in details), sum(d["true_samples"] for d in details)
    return {"events": events, "found": found, "recall": _ratio(found, events),
            "samples": samples, "true_samples": true, "false_samples": samples - true,
            "precision": _ratio(true, samples),
            "samples_on_no_event_clips": sum(d["samples"] for d in details if d["kind"] == "no-event"),
            "matched_samples": sum(d["matched_samples"] for d in details),
            "frame_err_window_median": _median(win), "frame_err_window_max": _max(win),
            "frame_err_center_median": _median(ctr), "frame_err_center_max": _max(ctr),
            "point_in_box_rate": _ratio(in_box, boxed)}


def score_labels(dataset_rows: list[dict], labels: Labels, rejected: list[dict] | None = None,
                 frame_tolerance: int = 0, box_margin: float = 0.0,
                 thresholds: tuple[float, ...] = CONFIDENCE_THRESHOLDS) -> dict:
    """The report of the module doc for rows (as :func:`scoring.load_dataset_rows` gives them) and
    rejects (``report.json``'s ``rejected``) against ``labels``."""
    if frame_tolerance < 0 or not (math.isfinite(box_margin) and box_margin >= 0):
        raise LabelScoreError("--frame-tolerance and --box-margin must be numbers >= 0")
    keys = sorted(labels.clips, key=len, reverse=True)
    rows_by_clip: dict[str, list[dict]] = defaultdict(list)
    unlabelled: Counter = Counter()
    all_rows = [_row(r) for r in dataset_rows]
    for r in all_rows:
        k = clip_key(r["clip_uri"] or "", keys)
        if k is None:
            unlabelled[str(r["clip_uri"])] += 1
        else:
            rows_by_clip[k].append(r)
    rejects_by_clip: dict[str, list[dict]] = defaultdict(list)
    for x in rejected or []:
        if isinstance(x, dict) and x.get("clip_uri"):
            k = clip_key(str(x["clip_uri"]), keys)
            if k is not None:
                rejects_by_clip[k].append(x)

    def score(rows_of) -> list[dict]:
        return [_score_clip(k, clip, rows_of(k), frame_tolerance, box_margin, rejects_by_clip.get(k, []))
                for k, clip in sorted(labels.clips.items())]

    details = score(lambda k: rows_by_clip.get(k, []))
    by_confidence = None
    if any(r["confidence"] is not None for r in all_rows):
        by_confidence = []
        for t in thresholds:
            def kept(k, t=np.float32(t)):
                return [r for r in rows_by_clip.get(k, []) if np.float32(r["confidence"] or 0.0) >= t]
            tot = _totals(score(kept))
            by_confidence.append({"threshold": float(t), **{n: tot[n] for n in (
                "samples", "true_samples", "false_samples", "precision", "found", "recall")}})
    report = {"clips": len(details), "clips_in_run": sum(d["in_run"] for d in details), **_totals(details),
              "frame_tolerance": frame_tolerance, "box_margin_px": box_margin,
              "unlabelled_rows": sum(unlabelled.values()), "unlabelled_clips": sorted(unlabelled),
              "clips_not_in_run": [d["clip"] for d in details if not d["in_run"]],
              "rejects": sum(len(v) for v in rejects_by_clip.values()),
              "by_confidence": by_confidence, "details": details}
    for d in details:
        del d["_errs"]
    return report


def score_run(out_dir: str | Path, labels_path: str | Path, frame_tolerance: int = 0,
              box_margin: float = 0.0) -> dict:
    """Score the run in ``out_dir`` (its dataset and report.json) against a labels file."""
    labels, root = load_labels(labels_path)
    out = Path(out_dir)
    if not out.is_dir():
        raise LabelScoreError(f"{out_dir}: no such run directory")
    report_path = out / "report.json"
    rejected, have_report = [], report_path.exists()
    if have_report:
        try:
            rejected = json.loads(report_path.read_text()).get("rejected") or []
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as e:
            raise LabelScoreError(f"{report_path}: cannot read the run report ({type(e).__name__})") from None
    report = score_labels(load_dataset_rows(out), labels, rejected, frame_tolerance, box_margin)
    return {"labels": str(labels_path), "root": str(root), "run": str(out_dir),
            "report_json": have_report, **report}


# -------------------------------------------------------------------------------- format


def format_label_score(report: dict) -> str:
    """One line per clip (with its rejects, missed events and false samples below it), the overall
    figures and the confidence table."""
    def num(v, fmt=".2f"):
        return "-" if v is None else format(v, fmt)

    def errs(d):
        if d["frame_err_window_median"] is None:
            return "-"
        return (f"{num(d['frame_err_window_median'], 'g')}/{num(d['frame_err_window_max'], 'g')}  "
                f"{num(d['frame_err_center_median'], 'g')}/{num(d['frame_err_center_max'], 'g')}")

    width = max([len(d["clip"]) for d in report["details"]] + [4])
    lines = [f"labels {report['labels']}  root {report['root']}  run {report['run']}  "
             f"(frame tolerance {report['frame_tolerance']}, box margin {num(report['box_margin_px'], 'g')} px)"]
    if not report["report_json"]:
        lines.append("no report.json in the run: rejects unknown")
    lines.append(f"{'clip':<{width}}  {'kind':<8}{'events':>7}{'found':>6}{'samples':>8}{'false':>6}"
                 f"  frame err to window med/max, to centre med/max")
    for d in report["details"]:
        if not d["in_run"]:
            lines.append(f"{d['clip']:<{width}}  {d['kind']:<8}{d['events']:>7}  not in the run")
            continue
        lines.append(f"{d['clip']:<{width}}  {d['kind']:<8}{d['events']:>7}{d['found']:>6}{d['samples']:>8}"
                     f"{d['false_samples']:>6}  {errs(d)}")
        for e in d["event_details"]:
            if not e["found"]:
                lines.append(f"    missed event {e['index']} {e['contact_window']} {e['hand']}"
                             f"{' ' + e['object'] if e['object'] else ''}: {e['why']}")
        for r in d["rows"]:
            if not r["true"]:
                lines.append(f"    false sample at frame {r['contact_frame']} ({r['hand_side']}): {r['why']}")
        for (stage, reason), n in Counter((x["stage"], x["reason"]) for x in d["rejects"]).items():
            lines.append(f"    rejected at {stage}{f' ({n}x)' if n > 1 else ''}: {reason}")
    lines.append(f"overall: clips {report['clips']} (in the run {report['clips_in_run']})  events {report['events']}  "
                 f"found {report['found']}  recall {num(report['recall'], '.3f')}")
    lines.append(f"samples {report['samples']}  true {report['true_samples']}  false {report['false_samples']} "
                 f"(on no-event clips {report['samples_on_no_event_clips']})  precision {num(report['precision'], '.3f')}")
    lines.append(f"contact frame error of {report['matched_samples']} matched samples: to the window median "
                 f"{num(report['frame_err_window_median'], 'g')} max {num(report['frame_err_window_max'], 'g')}, "
                 f"to the centre median {num(report['frame_err_center_median'], 'g')} "
                 f"max {num(report['frame_err_center_max'], 'g')}; point in box {num(report['point_in_box_rate'], '.3f')}")
    lines.append(f"unlabelled rows {report['unlabelled_rows']} ({len(report['unlabelled_clips'])} clips)  "
                 f"rejects on labelled clips {report['rejects']}  clips not in the run {len(report['clips_not_in_run'])}")
    if report["by_confidence"] is None:
        lines.append("confidence: no row has one")
    else:
        lines.append(f"{'confidence >=':<14}{'samples':>8}{'precision':>10}{'recall':>8}")
        for c in report["by_confidence"]:
            lines.append(f"{c['threshold']:<14.1f}{c['samples']:>8}{num(c['precision'], '.3f'):>10}"
                         f"{num(c['recall'], '.3f'):>8}")
    return "\n".join(lines)
