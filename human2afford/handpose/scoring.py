"""Score hand estimates against labelled real hands (the detection and PCK rule of docs/hands.md).

A labelled hand counts as detected when a predicted hand's joint centroid lies inside its labelled
box grown by 25 % on each side (the nearest such prediction is its match, each prediction used
once). PCK@0.2: a labelled joint is correct when the matched prediction's joint lies within
0.2 x the longer side of the labelled box; averaged over the labelled joints of detected hands.
Predictions come as the `h2a hands --json` objects, so the scorer grades what the command prints.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from human2afford.handpose.labelled import LabelledHand

BOX_GROWTH = 0.25
PCK_FRACTION = 0.2
TARGETS = {"detected_large_frac": 0.90, "detected_coco": 5, "pck": 0.85}


def _grown(box_xywh, growth: float = BOX_GROWTH) -> tuple[float, float, float, float]:
    x, y, w, h = box_xywh
    return x - growth * w, y - growth * h, x + (1 + growth) * w, y + (1 + growth) * h


def match_hand(label: LabelledHand, predictions: list[dict], taken: set[int]) -> int | None:
    """Index of the free prediction whose joint centroid lies in the grown box, nearest the box centre."""
    x0, y0, x1, y1 = _grown(label.box_xywh)
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    best, best_d = None, np.inf
    for i, p in enumerate(predictions):
        if i in taken:
            continue
        c = np.asarray(p["joints_uv"], np.float64).mean(0)
        if x0 <= c[0] <= x1 and y0 <= c[1] <= y1 and np.linalg.norm(c - centre) < best_d:
            best, best_d = i, float(np.linalg.norm(c - centre))
    return best


def pck(label: LabelledHand, prediction: dict, fraction: float = PCK_FRACTION) -> tuple[int, int]:
    """(correct, labelled) joints of one matched hand."""
    limit = fraction * max(label.box_xywh[2], label.box_xywh[3])
    pred = np.asarray(prediction["joints_uv"], np.float64)
    d = np.linalg.norm(pred[label.visible] - label.joints_uv[label.visible], axis=1)
    return int((d <= limit).sum()), int(label.visible.sum())


def score_hands(labels: list[LabelledHand], predictions_by_image: dict[str, list[dict]]) -> dict:
    """Per dataset and overall: labelled, detected, PCK@0.2 (over detected hands), side agreement
    where the labels give a side. ``predictions_by_image``: image path -> its hand objects."""
    per = defaultdict(lambda: {"labelled": 0, "detected": 0, "correct": 0, "joints": 0, "side_right": 0, "side_known": 0})
    taken: dict[str, set[int]] = defaultdict(set)
    for label in labels:
        key = str(label.image)
        preds = predictions_by_image.get(key, [])
        row = per[label.dataset]
        row["labelled"] += 1
        i = match_hand(label, preds, taken[key])
        if i is None:
            continue
        taken[key].add(i)
        row["detected"] += 1
        c, n = pck(label, preds[i])
        row["correct"] += c
        row["joints"] += n
        if label.side is not None:
            row["side_known"] += 1
            row["side_right"] += int(preds[i]["side"] == label.side)
    return _summary(per)


def _summary(per: dict) -> dict:
    total = {k: sum(r[k] for r in per.values()) for k in ("labelled", "detected", "correct", "joints", "side_right", "side_known")}
    large = [r for d, r in per.items() if d != "coco"]
    out = {"datasets": {d: {"labelled": r["labelled"], "detected": r["detected"],
                            "pck": r["correct"] / r["joints"] if r["joints"] else None,
                            "side_accuracy": r["side_right"] / r["side_known"] if r["side_known"] else None}
                        for d, r in per.items()},
           "labelled": total["labelled"], "detected": total["detected"],
           "detected_large": sum(r["detected"] for r in large), "labelled_large": sum(r["labelled"] for r in large),
           "detected_coco": per["coco"]["detected"] if "coco" in per else 0,
           "pck": total["correct"] / total["joints"] if total["joints"] else 0.0,
           "side_accuracy": total["side_right"] / total["side_known"] if total["side_known"] else None}
    out["detected_large_frac"] = out["detected_large"] / out["labelled_large"] if out["labelled_large"] else 0.0
    out["passed"] = (out["detected_large_frac"] >= TARGETS["detected_large_frac"]
                     and out["detected_coco"] >= TARGETS["detected_coco"] and out["pck"] >= TARGETS["pck"])
    return out


def images_of(labels: list[LabelledHand]) -> list[Path]:
    return sorted({label.image for label in labels})


def score_real_data(data_root: str | Path, config=None, fov_deg: float = 60.0) -> dict:
    """Run the `h2a hands --json` path over every labelled image under ``data_root`` (the
    ``mmpose/tests/data`` folder) and score it; raises RuntimeError if an image was unreadable."""
    import io
    import json

    from human2afford.handpose import make_estimator
    from human2afford.handpose.cli import intrinsics_policy, run_hands
    from human2afford.handpose.labelled import load_labelled_hands

    labels = load_labelled_hands(data_root)
    out, err = io.StringIO(), io.StringIO()
    images = [str(p) for p in images_of(labels)]
    if run_hands(images, make_estimator(config), intrinsics_policy(None, fov_deg), as_json=True, out=out, err=err):
        raise RuntimeError(err.getvalue().strip())
    predictions = {}
    for line in out.getvalue().splitlines():
        record = json.loads(line)
        predictions[record["image"]] = record["hands"]
    return score_hands(labels, predictions)


if __name__ == "__main__":  # python -m human2afford.handpose.scoring ../shared/realdata/mmpose/tests/data [key=value ...]
    import json
    import sys

    from human2afford.config import ConfigError
    from human2afford.handpose.cli import load_hand_config

    if len(sys.argv) < 2:
        print("usage: python -m human2afford.handpose.scoring MMPOSE_TESTS_DATA [key=value ...]", file=sys.stderr)
        sys.exit(2)
    try:  # key=value: the estimator's knobs, as `h2a hands --set` takes them
        config = load_hand_config(None, sys.argv[2:])
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    try:
        print(json.dumps(score_real_data(sys.argv[1], config), indent=1))
    except (OSError, RuntimeError, ValueError) as e:  # no labels there, or an unreadable image
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
