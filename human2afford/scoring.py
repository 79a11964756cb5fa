"""Grade a pipeline's training samples against the ground truth of synthetic clips.

Each clip `STEM.mp4` (or `STEM.mcap`, any clip extension) with a `STEM.gt.json` beside it
(docs/format.md, "Ground truth") is matched to the dataset rows whose `clip_uri` ends in that
file (by file stem, so the extension does not matter); of those, the row
whose `contact_frame` is closest to the ground truth's is graded:

- uv: distance (px) from the row's `contact_uv` to the 2-D segment between the ground-truth
  pair's two fingertips at the ground-truth contact frame (`fingertips_uv_contact`, else the
  sidecar's `hands` entry of that frame); success within 15 px.
- rotation: `min(angle(R_pred, R_gt), angle(R_pred Rz(pi), R_gt))` degrees (jaw symmetry).
- finger pair: exact match. Mask: IoU of the row's mask with the ground truth's mask of the row's
  `pre_contact_frame` (`object_masks`, a `masks.npz` of per-frame masks: what of the rigid thing
  that moves with the grasp is seen in that frame, the hand and arm hiding it too), else with
  `mask0.png` (frame 0; the object is static until the lift). dz: |z_pred - z_gt| of `contact_xyz`
  (metres).
- precision: of all the rows of the clips with ground truth (not only the graded one), those whose
  `contact_frame` is within 6 frames of the ground truth's (a real grasp, not a brush on the way).

Missing values grade as failures: no contact_uv -> not within 15 px, no quaternion -> 180 deg,
no mask -> IoU 0; a missing contact_xyz or contact_frame (or a missing mask0.png) is left out
of its median. Rows of clips without a gt.json are counted as `unmatched_rows`.
"""
from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq

UV_TOLERANCE_PX = 15.0
TRUE_EVENT_FRAMES = 6  # a sample this close to the ground truth's contact frame is that grasp
THRESHOLDS = {"yield": (">=", 0.90), "precision": (">=", 0.97), "uv_within_15px": (">=", 0.95),
              "rot_err_deg_median": ("<=", 3.0), "finger_pair_acc": (">=", 0.95),
              "mask_iou_median": (">=", 0.85), "dz_median_m": ("<=", 0.01)}
# the targets for clips with given hands and no depth (contact_xyz at the hand's scale)
NO_DEPTH_THRESHOLDS = {"yield": (">=", 0.85), "uv_within_15px": (">=", 0.90),
                       "rot_err_deg_median": ("<=", 3.0), "finger_pair_acc": (">=", 0.90),
                       "mask_iou_median": (">=", 0.75), "dz_median_m": ("<=", 0.02)}
PROFILES = {"annotated": THRESHOLDS, "no-depth": NO_DEPTH_THRESHOLDS}
PAIR_FINGERS = {"thumb-index": ("thumb", "index"), "thumb-middle": ("thumb", "middle"),
                "index-middle": ("index", "middle")}
TIP_JOINT = {"thumb": 4, "index": 8, "middle": 12}


def load_dataset_rows(out_dir: str | Path) -> list[dict]:
    """All rows of the Parquet files under `out_dir/dataset/` (names or folders starting with
    '.' or '_' are skipped: temporary and metadata files), in path order."""
    root = Path(out_dir) / "dataset"
    rows: list[dict] = []
    for path in sorted(root.rglob("*.parquet")):
        if any(part.startswith((".", "_")) for part in path.relative_to(root).parts):
            continue
        rows.extend(pq.read_table(path).to_pylist())
    return rows


def clip_stem(uri: str) -> str:
    """'s3://b/demo/clip_0003.mp4?x=1' or 'C:\\v\\clip_0003.mp4' -> 'clip_0003'."""
    name = re.split(r"[\\/]", re.split(r"[?#]", str(uri))[0].rstrip("/\\"))[-1]
    return name.rsplit(".", 1)[0] if "." in name else name


def load_ground_truth(videos_dir: str | Path) -> dict[str, dict]:
    """{stem: gt dict} for every `*.gt.json` in `videos_dir`, with `fingertips_uv_contact`
    filled from the sidecar when the gt lacks it, and `_mask_path` set."""
    out = {}
    for path in sorted(Path(videos_dir).glob("*.gt.json")):
        stem = path.name[: -len(".gt.json")]
        gt = json.loads(path.read_text())
        if "fingertips_uv_contact" not in gt:
            gt["fingertips_uv_contact"] = _sidecar_tips(path.with_name(f"{stem}.json"),
                                                        int(gt["contact_frame"]))
        gt["_mask_path"] = path.with_name(gt.get("object_mask_frame0", f"{stem}.mask0.png"))
        if gt.get("object_masks"):
            gt["_masks_path"] = path.with_name(gt["object_masks"])
        out[stem] = gt
    return out


def ground_truth_mask(gt: dict, frame: int | None = None) -> np.ndarray | None:
    """(H, W) bool: the ground truth's object mask in ``frame`` (from ``object_masks`` where the
    gt has them and the frame is in range), else mask0.png's; None when neither can be read."""
    path = gt.get("_masks_path")
    if path is not None and frame is not None and Path(path).exists():
        with np.load(path) as z:
            masks = z["masks"]
        if 0 <= int(frame) < len(masks):
            return masks[int(frame)].astype(bool)
    mask = cv2.imread(str(gt["_mask_path"]), cv2.IMREAD_UNCHANGED)
    return None if mask is None else mask > 127


def _sidecar_tips(sidecar: Path, frame: int) -> dict | None:
    if not sidecar.exists():
        return None
    hands = json.loads(sidecar.read_text()).get("hands") or []
    entry = next((h for h in hands if int(h["frame"]) == frame), None)
    if entry is None:
        return None
    return {f: list(entry["joints_uv"][j]) for f, j in TIP_JOINT.items()}


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point p (2,) to the segment a-b (2,) (a point when a == b)."""
    ab = b - a
    denom = float(ab @ ab)
    s = 0.0 if denom == 0 else float(np.clip((p - a) @ ab / denom, 0, 1))
    return float(np.linalg.norm(p - (a + s * ab)))


def quat_matrix(q) -> np.ndarray:
    """(4,) quaternion (w, x, y, z), any norm -> (3, 3) rotation."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotation_error_deg(q_pred, q_gt) -> float:
    """Conventions' symmetric gripper rotation error in degrees (a turn by pi about z is free)."""
    Rp, Rg = quat_matrix(q_pred), quat_matrix(q_gt)
    flip = np.diag([-1.0, -1.0, 1.0])  # Rz(pi)

    def angle(A, B):
        return float(np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1))))

    return min(angle(Rp, Rg), angle(Rp @ flip, Rg))


def _decode_mask(data) -> np.ndarray | None:
    if not data:
        return None
    img = cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        return None
    return (img if img.ndim == 2 else img[..., 0]) > 127


def mask_iou(pred: np.ndarray | None, gt: np.ndarray) -> float:
    """IoU of two boolean masks; `pred` is resized (nearest) to `gt`'s shape; None -> 0."""
    if pred is None:
        return 0.0
    if pred.shape != gt.shape:
        pred = cv2.resize(pred.astype(np.uint8), gt.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    union = np.logical_or(pred, gt).sum()
    return 1.0 if union == 0 else float(np.logical_and(pred, gt).sum() / union)


def _present(row: dict, key: str) -> bool:
    v = row.get(key)
    return v is not None and not (isinstance(v, float) and np.isnan(v))


def grade_row(row: dict, gt: dict) -> dict:
    """Per-clip detail for one sample (see module doc)."""
    tips = gt.get("fingertips_uv_contact")
    if tips:  # by finger name, or the pair's two tips in the pair's order
        pair = PAIR_FINGERS[gt["finger_pair"]] if isinstance(tips, dict) else (0, 1)
        a, b = (np.asarray(tips[f], float) for f in pair)
    else:  # no fingertips anywhere: grade against the contact point itself
        a = b = np.asarray(gt["contact_uv"], float)
    uv_px = segment_distance(np.asarray(row["contact_uv"], float), a, b) \
        if _present(row, "contact_uv") else None
    rot = rotation_error_deg(row["contact_quat_wxyz"], gt["contact_quat_wxyz"]) \
        if _present(row, "contact_quat_wxyz") else 180.0
    gt_mask = ground_truth_mask(gt, row.get("pre_contact_frame") if _present(row, "pre_contact_frame") else None)
    dz = abs(float(row["contact_xyz"][2]) - float(gt["contact_xyz"][2])) \
        if _present(row, "contact_xyz") else None
    frame_err = abs(int(row["contact_frame"]) - int(gt["contact_frame"])) \
        if _present(row, "contact_frame") else None
    return {"sample_id": row.get("sample_id"), "contact_frame": row.get("contact_frame"),
            "contact_frame_gt": int(gt["contact_frame"]), "contact_frame_abs_err": frame_err,
            "uv_dist_px": uv_px, "uv_within_15px": uv_px is not None and uv_px <= UV_TOLERANCE_PX,
            "rot_err_deg": rot, "finger_pair": row.get("finger_pair"),
            "finger_pair_gt": gt["finger_pair"], "finger_pair_ok": row.get("finger_pair") == gt["finger_pair"],
            "mask_iou": None if gt_mask is None else mask_iou(_decode_mask(row.get("mask")), gt_mask),
            "dz_m": dz}


def _median(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def _mean(values) -> float:
    vals = list(values)
    return float(np.mean(vals)) if vals else 0.0


def profile_for(dataset_rows: list[dict]) -> str:
    """``no-depth`` when every sample says it has no depth, else ``annotated``."""
    if dataset_rows and all(r.get("depth_source") == "none" for r in dataset_rows):
        return "no-depth"
    return "annotated"


def score_dataset(dataset_rows: list[dict], videos_dir: str | Path, profile: str | None = None) -> dict:
    """Metrics, per-clip details and pass/fail against the thresholds of ``profile`` (default:
    :func:`profile_for` the rows), overall and per object kind and grasp kind, and (for clips whose
    gt.json says so) per hand path and for the clips whose hand passes over a distractor."""
    profile = profile or profile_for(dataset_rows)
    thresholds = PROFILES[profile]
    gts = load_ground_truth(videos_dir)
    by_stem: dict[str, list[dict]] = defaultdict(list)
    for row in dataset_rows:
        by_stem[clip_stem(row.get("clip_uri", ""))].append(row)
    details = []
    for stem, gt in gts.items():
        rows = by_stem.get(stem, [])
        if not rows:
            details.append({"clip": stem, "samples": 0})
            continue
        best = min(rows, key=lambda r: (abs(int(r["contact_frame"]) - int(gt["contact_frame"]))
                                        if _present(r, "contact_frame") else 1 << 30,
                                        str(r.get("sample_id"))))
        true = sum(_present(r, "contact_frame") and abs(int(r["contact_frame"]) - int(gt["contact_frame"]))
                   <= TRUE_EVENT_FRAMES for r in rows)
        details.append({"clip": stem, "samples": len(rows), "true_samples": true, **grade_row(best, gt)})
    for d in details:
        gt = gts[d["clip"]]
        d["kind"] = str(gt.get("object_kind") or gt.get("object") or "unknown")
        d["functional_part"] = _functional_part(gt)
    report = {"profile": profile, **_figures(details), "samples": sum(d["samples"] for d in details),
              "unmatched_rows": sum(len(v) for k, v in by_stem.items() if k not in gts),
              "details": details, "thresholds": {k: list(v) for k, v in thresholds.items()}}
    report["passed"] = {k: _meets(report[k], op, limit) for k, (op, limit) in thresholds.items()}
    report["all_passed"] = all(report["passed"].values())
    groups = defaultdict(list)
    for d in details:
        groups[d["kind"]].append(d)
        groups["functional part" if d["functional_part"] else "whole object"].append(d)
        gt = gts[d["clip"]]
        if gt.get("hand_path"):  # synthetic clips: where the hand came from, what it passed over
            groups[f"hand path {gt['hand_path']}"].append(d)
        if gt.get("passes_over"):
            groups["passes over"].append(d)
    report["by_kind"] = {name: _figures(ds) for name, ds in sorted(groups.items())}
    return report


def _functional_part(gt: dict) -> bool:
    """The conventions' ``functional_part``; for older synthetic clips, a grasp part other than
    the body (a handle, a handle bar)."""
    if "functional_part" in gt:
        return bool(gt["functional_part"])
    return str(gt.get("grasp_part", "body")) != "body"


def _figures(details: list[dict]) -> dict:
    """The headline figures over some clips' details."""
    graded = [d for d in details if d["samples"]]
    return {
        "clips": len(details), "clips_with_samples": len(graded),
        "yield": len(graded) / len(details) if details else 0.0,
        "precision": (sum(d["true_samples"] for d in graded) / sum(d["samples"] for d in graded)) if graded else None,
        "false_samples": sum(d["samples"] - d["true_samples"] for d in graded),
        "uv_within_15px": _mean(d["uv_within_15px"] for d in graded),
        "rot_err_deg_median": _median(d["rot_err_deg"] for d in graded),
        "finger_pair_acc": _mean(d["finger_pair_ok"] for d in graded),
        "mask_iou_median": _median(d["mask_iou"] for d in graded),
        "dz_median_m": _median(d["dz_m"] for d in graded),
        "contact_frame_abs_err_median": _median(d["contact_frame_abs_err"] for d in graded),
    }


def _meets(value, op: str, limit: float) -> bool:
    if value is None:
        return False
    return value >= limit if op == ">=" else value <= limit


def format_score(report: dict) -> str:
    """A human-readable summary table plus one line per clip."""
    def num(v, fmt=".3f"):
        return "-" if v is None else format(v, fmt)

    lines = [f"clips {report['clips']}  with samples {report['clips_with_samples']}  "
             f"samples {report['samples']}  unmatched rows {report['unmatched_rows']}  "
             f"thresholds: {report['profile']}",
             f"{'metric':<30}{'value':>10}  {'threshold':<10}{'result':>7}"]
    for key, (op, limit) in PROFILES[report["profile"]].items():
        lines.append(f"{key:<30}{num(report[key]):>10}  {op + ' ' + str(limit):<10}"
                     f"{'PASS' if report['passed'][key] else 'FAIL':>7}")
    lines.append(f"{'contact_frame_abs_err_median':<30}{num(report['contact_frame_abs_err_median'], '.1f'):>10}")
    lines.append(f"overall: {'PASS' if report['all_passed'] else 'FAIL'}")
    lines.append(f"{'by kind':<18}{'clips':>6}{'yield':>7}{'prec':>7}{'uv15':>7}{'rot':>7}{'pair':>7}{'iou':>7}{'dz_m':>8}")
    for name, f in report["by_kind"].items():
        lines.append(f"{name:<18}{f['clips']:>6}{num(f['yield'], '.2f'):>7}{num(f['precision'], '.2f'):>7}"
                     f"{num(f['uv_within_15px'], '.2f'):>7}"
                     f"{num(f['rot_err_deg_median'], '.2f'):>7}{num(f['finger_pair_acc'], '.2f'):>7}"
                     f"{num(f['mask_iou_median'], '.2f'):>7}{num(f['dz_median_m'], '.4f'):>8}")
    lines.append(f"{'clip':<14}{'frame/gt':>10}{'uv_px':>8}{'rot_deg':>9}  {'pair (gt)':<28}"
                 f"{'iou':>6}{'dz_m':>8}")
    for d in report["details"]:
        if not d["samples"]:
            lines.append(f"{d['clip']:<14}  no sample")
            continue
        pair = f"{d['finger_pair']} ({d['finger_pair_gt']})"
        lines.append(f"{d['clip']:<14}{str(d['contact_frame']) + '/' + str(d['contact_frame_gt']):>10}"
                     f"{num(d['uv_dist_px'], '.1f'):>8}{num(d['rot_err_deg'], '.2f'):>9}  {pair:<28}"
                     f"{num(d['mask_iou'], '.2f'):>6}{num(d['dz_m'], '.4f'):>8}"
                     + (f"  {d['samples'] - d['true_samples']} false sample(s)" if d["samples"] > d["true_samples"] else ""))
    return "\n".join(lines)
