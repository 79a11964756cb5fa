"""The scorer: perfect rows score perfectly; each kind of error fails its own metric."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from scipy.spatial.transform import Rotation

from human2afford.scoring import (THRESHOLDS, clip_stem, format_score, load_dataset_rows,
                                  quat_matrix, rotation_error_deg, score_dataset)

W, H = 64, 48
PAIRS = ("thumb-index", "thumb-middle", "index-middle", "thumb-index")


def quat(R: np.ndarray) -> list[float]:
    """(3, 3) rotation -> [w, x, y, z] with w >= 0."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return (q if w >= 0 else -q).tolist()


def rot(axis: str, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def png(mask: np.ndarray) -> bytes:
    return cv2.imencode(".png", mask.astype(np.uint8) * 255)[1].tobytes()


@pytest.fixture()
def videos(tmp_path: Path) -> Path:
    """Four clips' gt.json + mask0.png; clip_0003 has no fingertips in its gt, only a sidecar."""
    rng = np.random.default_rng(0)
    for i, pair in enumerate(PAIRS):
        stem = f"clip_{i:04d}"
        mask = np.zeros((H, W), bool)
        mask[10 + i:30 + i, 15:40] = True
        cv2.imwrite(str(tmp_path / f"{stem}.mask0.png"), mask.astype(np.uint8) * 255)
        R = rot("x", rng.uniform(0, 360)) @ rot("y", rng.uniform(0, 360)) @ rot("z", 30)
        tips = {"thumb": [20.0, 20.0 + i], "index": [36.0, 24.0 + i], "middle": [34.0, 30.0]}
        a, b = pair.split("-")
        gt = {"contact_frame": 30 + i, "contact_uv": np.mean([tips[a], tips[b]], 0).tolist(),
              "contact_xyz": [0.01, 0.02, 0.5 + 0.01 * i], "contact_quat_wxyz": quat(R),
              "finger_pair": pair, "object_mask_frame0": f"{stem}.mask0.png"}
        if i < 3:
            gt["fingertips_uv_contact"] = tips
        else:
            joints = np.zeros((21, 2))
            for f, j in (("thumb", 4), ("index", 8), ("middle", 12)):
                joints[j] = tips[f]
            side = {"hands": [{"frame": gt["contact_frame"] - 1, "joints_uv": np.zeros((21, 2)).tolist()},
                              {"frame": gt["contact_frame"], "side": "right",
                               "joints_uv": joints.tolist()}]}
            (tmp_path / f"{stem}.json").write_text(json.dumps(side))
        (tmp_path / f"{stem}.gt.json").write_text(json.dumps(gt))
    return tmp_path


def rows_from_gt(videos: Path) -> list[dict]:
    rows = []
    for path in sorted(videos.glob("*.gt.json")):
        gt = json.loads(path.read_text())
        stem = path.name[:-8]
        mask = cv2.imread(str(videos / gt["object_mask_frame0"]), cv2.IMREAD_UNCHANGED) > 0
        rows.append({"sample_id": f"{stem}-s", "clip_uri": f"s3://bucket/demo/{stem}.mp4",
                     "pre_contact_frame": gt["contact_frame"] - 6, "contact_frame": gt["contact_frame"],
                     "width": W, "height": H, "mask": png(mask), "fx": 60.0, "fy": 60.0,
                     "cx": 31.5, "cy": 23.5, "contact_uv": gt["contact_uv"],
                     "contact_xyz": gt["contact_xyz"], "contact_quat_wxyz": gt["contact_quat_wxyz"],
                     "finger_pair": gt["finger_pair"], "hand_side": "right"})
    return rows


def test_perfect_rows_score_perfectly(videos):
    r = score_dataset(rows_from_gt(videos), videos)
    assert r["clips"] == r["clips_with_samples"] == 4 and r["yield"] == 1.0
    assert r["uv_within_15px"] == 1.0 and r["finger_pair_acc"] == 1.0
    assert r["rot_err_deg_median"] < 1e-3 and r["mask_iou_median"] == 1.0
    assert r["dz_median_m"] == 0.0 and r["contact_frame_abs_err_median"] == 0.0
    assert r["all_passed"] and set(r["passed"]) == set(THRESHOLDS)
    assert all(d["uv_dist_px"] < 1e-9 for d in r["details"])


def test_wrong_pair_fails_only_pair_accuracy(videos):
    rows = rows_from_gt(videos)
    for row in rows:
        row["finger_pair"] = "index-middle" if row["finger_pair"] != "index-middle" else "thumb-index"
    r = score_dataset(rows, videos)
    assert r["finger_pair_acc"] == 0.0 and not r["passed"]["finger_pair_acc"]
    assert all(v for k, v in r["passed"].items() if k != "finger_pair_acc")


def test_rotation_by_90_about_x_fails_but_rz_pi_is_free(videos):
    rows = rows_from_gt(videos)
    for row in rows:
        R = quat_matrix(row["contact_quat_wxyz"])
        row["contact_quat_wxyz"] = quat(R @ rot("x", 90))
    r = score_dataset(rows, videos)
    assert abs(r["rot_err_deg_median"] - 90) < 1e-3 and not r["passed"]["rot_err_deg_median"]
    rows = rows_from_gt(videos)
    for row in rows:
        R = quat_matrix(row["contact_quat_wxyz"])
        row["contact_quat_wxyz"] = [-v for v in quat(R @ rot("z", 180))]  # and the sign flip
    r = score_dataset(rows, videos)
    assert r["rot_err_deg_median"] < 1e-3 and r["all_passed"]
    q = quat(rot("z", 30))
    assert abs(rotation_error_deg(quat(rot("z", 150)), q) - 60) < 1e-6  # 120 deg or 60 via pi


def test_shifted_mask_fails_iou(videos):
    rows = rows_from_gt(videos)
    for row in rows:
        mask = cv2.imdecode(np.frombuffer(row["mask"], np.uint8), cv2.IMREAD_UNCHANGED) > 0
        row["mask"] = png(np.roll(mask, 10, axis=1))
    r = score_dataset(rows, videos)
    assert r["mask_iou_median"] < 0.85 and not r["passed"]["mask_iou_median"]
    assert r["passed"]["uv_within_15px"] and r["passed"]["rot_err_deg_median"]


def test_uv_is_graded_against_the_fingertip_segment(videos):
    rows = rows_from_gt(videos)
    gt0 = json.loads((videos / "clip_0000.gt.json").read_text())
    tips = gt0["fingertips_uv_contact"]
    rows[0]["contact_uv"] = tips["thumb"]  # an end of the segment: 0 px
    rows[1]["contact_uv"] = [rows[1]["contact_uv"][0], rows[1]["contact_uv"][1] + 20]  # 20 px off
    r = score_dataset(rows, videos)
    d = {x["clip"]: x for x in r["details"]}
    assert d["clip_0000"]["uv_within_15px"] and d["clip_0000"]["uv_dist_px"] < 1e-9
    assert not d["clip_0001"]["uv_within_15px"] and d["clip_0001"]["uv_dist_px"] > 15
    assert r["uv_within_15px"] == 0.75 and not r["passed"]["uv_within_15px"]


def test_missing_clip_and_closest_contact_frame(videos):
    rows = [row for row in rows_from_gt(videos) if "clip_0002" not in row["clip_uri"]]
    decoy = dict(rows[0], sample_id="decoy", contact_frame=rows[0]["contact_frame"] + 9,
                 finger_pair="index-middle")
    rows.append(decoy)
    rows.append(dict(rows[1], clip_uri="/data/other/clip_9999.mp4"))
    r = score_dataset(rows, videos)
    assert r["clips_with_samples"] == 3 and r["yield"] == 0.75 and not r["passed"]["yield"]
    assert r["unmatched_rows"] == 1 and r["finger_pair_acc"] == 1.0  # the decoy is not graded
    d = {x["clip"]: x for x in r["details"]}
    assert d["clip_0002"]["samples"] == 0 and d["clip_0000"]["samples"] == 2
    text = format_score(r)
    assert "FAIL" in text and "clip_0002" in text and "rot_err_deg_median" in text


def test_dz_and_missing_fields(videos):
    rows = rows_from_gt(videos)
    for row in rows:
        row["contact_xyz"] = [row["contact_xyz"][0], row["contact_xyz"][1], row["contact_xyz"][2] + 0.02]
    rows[0]["mask"] = None
    rows[1]["contact_quat_wxyz"] = None
    r = score_dataset(rows, videos)
    assert abs(r["dz_median_m"] - 0.02) < 1e-9 and not r["passed"]["dz_median_m"]
    d = {x["clip"]: x for x in r["details"]}
    assert d["clip_0000"]["mask_iou"] == 0.0 and d["clip_0001"]["rot_err_deg"] == 180.0


def test_load_dataset_rows_skips_hidden_and_temp_files(tmp_path):
    ds = tmp_path / "dataset"
    (ds / "part=1").mkdir(parents=True)
    table = pa.table({"sample_id": ["a", "b"], "clip_uri": ["x/clip_0001.mp4", "clip_0002.mkv"]})
    pq.write_table(table, ds / "shard-0.parquet")
    pq.write_table(table.slice(0, 1), ds / "part=1" / "shard-1.parquet")
    pq.write_table(table, ds / "_tmp.parquet")
    pq.write_table(table, ds / ".shard-2.parquet")
    (ds / "_staging").mkdir()
    pq.write_table(table, ds / "_staging" / "s.parquet")
    rows = load_dataset_rows(tmp_path)
    assert [r["sample_id"] for r in rows] == ["a", "a", "b"]  # part=1/... sorts first


def test_clip_stem():
    assert clip_stem("s3://b/demo/clip_0003.mp4") == "clip_0003"
    assert clip_stem("file:///data/clip_0003.mp4?versionId=2") == "clip_0003"
    assert clip_stem("C:\\videos\\clip_0003.mkv") == "clip_0003"
    assert clip_stem("clip_0003") == "clip_0003"


def test_generated_clip_scores_perfectly(tmp_path):
    from human2afford.synth import generate

    generate(tmp_path, 1, 11, (160, 120), frames=34)
    gt = json.loads((tmp_path / "clip_0000.gt.json").read_text())
    mask = cv2.imread(str(tmp_path / gt["object_mask_frame0"]), cv2.IMREAD_UNCHANGED) > 0
    row = {"sample_id": "s", "clip_uri": str(tmp_path / "clip_0000.mp4"),
           "contact_frame": gt["contact_frame"], "mask": png(mask), "contact_uv": gt["contact_uv"],
           "contact_xyz": gt["contact_xyz"], "contact_quat_wxyz": gt["contact_quat_wxyz"],
           "finger_pair": gt["finger_pair"]}
    r = score_dataset([row], tmp_path)
    assert r["all_passed"] and r["rot_err_deg_median"] < 1e-3
    del gt["fingertips_uv_contact"]  # the sidecar's hand joints stand in
    (tmp_path / "clip_0000.gt.json").write_text(json.dumps(gt))
    assert score_dataset([row], tmp_path)["details"][0]["uv_dist_px"] < 0.01


def test_precision_counts_every_sample_of_a_clip(videos):
    """A sample 9 frames from the grasp (a brush on the way) is a false one, though not graded."""
    rows = rows_from_gt(videos)
    rows.append(dict(rows[0], sample_id="brush", contact_frame=rows[0]["contact_frame"] - 9))
    rows.append(dict(rows[1], sample_id="late", contact_frame=rows[1]["contact_frame"] + 6))  # within 6: true
    r = score_dataset(rows, videos)
    assert r["precision"] == 5 / 6 and r["false_samples"] == 1 and not r["passed"]["precision"]
    assert r["uv_within_15px"] == 1.0 and r["mask_iou_median"] == 1.0  # the closest rows are graded
    assert "1 false sample(s)" in format_score(r)


def test_mask_is_graded_against_the_pre_contact_frames_mask(videos):
    """With per-frame masks (what is seen of the object, the hand hiding part of it) the row's mask
    is compared with its I_p's; without a pre-contact frame, with mask0."""
    gt_path = videos / "clip_0000.gt.json"
    gt = json.loads(gt_path.read_text())
    masks = np.zeros((60, H, W), bool)
    masks[:] = cv2.imread(str(videos / gt["object_mask_frame0"]), cv2.IMREAD_UNCHANGED) > 0
    ip = gt["contact_frame"] - 6
    masks[ip, :, :25] = False  # a hand hides the left part in I_p
    np.savez_compressed(videos / "clip_0000.masks.npz", masks=masks)
    gt_path.write_text(json.dumps({**gt, "object_masks": "clip_0000.masks.npz"}))
    rows = rows_from_gt(videos)
    d = {x["clip"]: x for x in score_dataset(rows, videos)["details"]}
    assert d["clip_0000"]["mask_iou"] < 0.8  # mask0's pixels that I_p does not show
    rows[0]["mask"] = png(masks[ip])
    d = {x["clip"]: x for x in score_dataset(rows, videos)["details"]}
    assert d["clip_0000"]["mask_iou"] == 1.0
    rows[0].pop("pre_contact_frame")
    d = {x["clip"]: x for x in score_dataset(rows, videos)["details"]}
    assert d["clip_0000"]["mask_iou"] < 0.8
