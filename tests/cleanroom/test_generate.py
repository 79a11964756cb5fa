"""Invariants of the clean-room clip generator (its own labels, not the pipeline)."""
from __future__ import annotations

import json
import os

import av
import cv2
import numpy as np
import pytest

from tests.cleanroom import generate as G
from tests.cleanroom.geometry import union_sdf
from tests.cleanroom.scene import D_TIP, object_prims_world

SIZE = (320, 240)
CLIPS = [("easy", 11, 0), ("hard", 12, 0)]
TIP_OF = {"thumb-index": (4, 8), "thumb-middle": (4, 12), "index-middle": (8, 12)}


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    out = tmp_path_factory.mktemp("cleanroom")
    names = []
    for set_name, seed, idx in CLIPS:
        names += G.generate(str(out), 1, seed, set_name, SIZE, start=idx, verbose=False)
    plans = {n: G.plan_for(seed, s, idx, SIZE) for n, (s, seed, idx) in zip(names, CLIPS)}
    return out, names, plans


def _load(out, name):
    with open(os.path.join(out, name + ".json")) as f:
        side = json.load(f)
    with open(os.path.join(out, name + ".gt.json")) as f:
        gt = json.load(f)
    return side, gt


def _project(P, K):
    P = np.asarray(P, float)
    return np.stack([K["fx"] * P[..., 0] / P[..., 2] + K["cx"], K["fy"] * P[..., 1] / P[..., 2] + K["cy"]], -1)


def _gripper_R(J, side, pair):
    """The conventions' gripper frame, written out here independently of the generator."""
    a, b = TIP_OF[pair]
    y = J[b] - J[a]
    y /= np.linalg.norm(y)
    n = np.cross(J[5] - J[0], J[17] - J[0])
    n /= np.linalg.norm(n)
    if side == "left":
        n = -n
    z = n - (n @ y) * y
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z], axis=1), n


def _quat_to_R(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _true_joints_cam(p, t):
    return p.joints_world[t] @ p.R_cw.T + p.t_cw


def test_files_and_shapes(clips):
    out, names, plans = clips
    for n in names:
        side, gt = _load(out, n)
        T = gt["frames"]
        assert 60 <= T <= 120
        for ext in (".mp4", ".json", ".depth.npz", ".gt.json", ".mask0.png", ".masks.npz"):
            assert os.path.exists(os.path.join(out, n + ext)), ext
        with av.open(os.path.join(out, n + ".mp4")) as c:
            st = c.streams.video[0]
            assert st.codec_context.name == "h264"
            frames = [f for f in c.decode(video=0)]
            assert frames[0].format.name == "yuv420p"
            assert (frames[0].width, frames[0].height) == SIZE
            assert float(st.average_rate) == 30
        assert len(frames) == T
        d = np.load(os.path.join(out, side["depth"]))["depth"]
        assert d.shape == (T, SIZE[1], SIZE[0]) and d.dtype == np.uint16
        assert (d == 0).any() and (d > 0).mean() > 0.5
        m = np.load(os.path.join(out, gt["object_masks"]))["masks"]
        assert m.shape == (T, SIZE[1], SIZE[0]) and m.dtype == np.uint8 and set(np.unique(m)) <= {0, 1}
        m0 = cv2.imread(os.path.join(out, gt["object_mask_frame0"]), cv2.IMREAD_UNCHANGED)
        assert m0.shape == (SIZE[1], SIZE[0]) and set(np.unique(m0)) <= {0, 255}
        assert (m0 > 0).sum() > 20
        assert np.array_equal(m0 > 0, m[0] > 0)
        for k in ("contact_frame", "contact_uv", "contact_xyz", "contact_quat_wxyz", "finger_pair",
                  "object_mask_frame0", "object_kind", "functional_part", "fingertips_uv_contact"):
            assert k in gt


def test_joints_uv_is_projection_of_joints_cam(clips):
    out, names, plans = clips
    for n in names:
        side, gt = _load(out, n)
        K = side["intrinsics"]
        frames = [h["frame"] for h in side["hands"]]
        assert frames == sorted(set(frames))
        assert gt["contact_frame"] in frames
        for h in side["hands"]:
            J = np.asarray(h["joints_cam"])
            uv = np.asarray(h["joints_uv"])
            assert J.shape == (21, 3) and uv.shape == (21, 2)
            assert h["side"] == gt["hand_side"]
            assert np.abs(_project(J, K) - uv).max() < 0.01


def test_sidecar_noise_level(clips):
    out, names, plans = clips
    for n in names:
        side, gt = _load(out, n)
        p = plans[n]
        errs = [np.asarray(h["joints_cam"]) - _true_joints_cam(p, h["frame"]) for h in side["hands"]]
        std = float(np.std(np.concatenate(errs)))
        if gt["set"] == "hard":
            assert 0.0008 < std < 0.0035
        else:
            assert std < 0.001


def test_fingertips_touch_object_at_contact(clips):
    out, names, plans = clips
    for n in names:
        side, gt = _load(out, n)
        p = plans[n]
        c = gt["contact_frame"]
        K = side["intrinsics"]
        a, b = TIP_OF[gt["finger_pair"]]
        Jc = _true_joints_cam(p, c)
        tips_cam = Jc[[a, b]]
        assert np.allclose(tips_cam, gt["fingertips_xyz_contact"], atol=2e-6)
        assert np.abs(_project(tips_cam, K) - np.asarray(gt["fingertips_uv_contact"])).max() < 0.01
        # distance of the tip keypoints to the object surface (world frame)
        tips_w = (tips_cam - p.t_cw) @ p.R_cw
        sd = union_sdf(object_prims_world(p, c), tips_w)
        assert np.all(sd > 0.0) and np.all(sd < 0.006), sd
        assert np.allclose(sd, D_TIP, atol=1.5e-3), sd
        # a few frames before contact the pair is still open (tips farther from the surface)
        sd_before = union_sdf(object_prims_world(p, c - 4), ((_true_joints_cam(p, c - 4)[[a, b]] - p.t_cw) @ p.R_cw))
        assert sd_before.max() > D_TIP + 0.002
        # contact point: midpoint of the two surface points, projected; on the object at frame 0
        pts = np.asarray(gt["contact_points_xyz"])
        assert np.allclose(pts.mean(axis=0), gt["contact_midpoint_xyz"], atol=2e-6)
        assert np.abs(_project(np.asarray(gt["contact_midpoint_xyz"]), K) - gt["contact_uv"]).max() < 0.01
        assert np.abs(_project(np.asarray(gt["contact_xyz"]), K) - gt["contact_uv"]).max() < 0.01
        assert gt["contact_xyz"] == gt["contact_xyz_surface"]
        m0 = cv2.imread(os.path.join(out, gt["object_mask_frame0"]), cv2.IMREAD_UNCHANGED)
        u, v = np.round(gt["contact_uv"]).astype(int)
        assert m0[max(v - 2, 0):v + 3, max(u - 2, 0):u + 3].any()


def test_object_still_until_lift_then_moves(clips):
    out, names, plans = clips
    for n in names:
        side, gt = _load(out, n)
        p = plans[n]
        c, lf = gt["contact_frame"], gt["lift_frame"]
        hold = lf - c - 1
        assert gt["hold_frames"] == hold
        assert (3 <= hold <= 5) if gt["set"] == "hard" else (6 <= hold <= 12)
        mot = np.asarray(gt["object_motion_mm"])
        assert np.all(mot[:lf] == 0) and np.all(mot[lf:] > 0)
        for t in range(lf):
            assert np.array_equal(p.t_obj[t], p.t_obj[0]) and np.array_equal(p.R_obj[t], p.R_obj[0])
        # the first step of the motion
        step = mot[lf]
        assert (1.5 <= step <= 6.0) if gt["set"] == "hard" else (5.0 <= step <= 14.0)
        assert mot[-1] > mot[lf] + 10
        # the hand is at rest from the contact frame to the lift: wrist, thumb and the pair finger
        a, b = TIP_OF[gt["finger_pair"]]
        fingers = {8: range(5, 9), 12: range(9, 13)}[b]
        keep = [0, 1, 2, 3, 4] + list(fingers)
        J0 = p.joints_world[c][keep]
        for t in range(c, lf):
            assert np.abs(p.joints_world[t][keep] - J0).max() < 1e-9
        # and it was moving before
        assert np.abs(p.joints_world[c - 3][keep] - J0).max() > 1e-3
        # the fingers not in the grasp jitter (hard: 1-4 mm per frame; easy: well under 1 mm)
        free = [16, 20] + ([12] if b == 8 else [8])
        steps = [np.linalg.norm(p.joints_world[t + 1][free] - p.joints_world[t][free], axis=1).mean()
                 for t in range(c, lf - 1)]
        jit = float(np.mean(steps))
        assert (0.0006 < jit < 0.005) if gt["set"] == "hard" else (jit < 0.0008), jit
        # the object's first frame is unoccluded: mask 0 equals the object alone
        m = np.load(os.path.join(out, gt["object_masks"]))["masks"]
        assert m[0].sum() > 0
        assert (m[lf + 5] != m[0]).any()


def test_quaternion_matches_gripper_frame(clips):
    out, names, plans = clips
    for n in names:
        side, gt = _load(out, n)
        p = plans[n]
        q = np.asarray(gt["contact_quat_wxyz"])
        assert abs(np.linalg.norm(q) - 1) < 1e-6 and q[0] >= 0
        J = _true_joints_cam(p, gt["contact_frame"])
        R, n_palm = _gripper_R(J, gt["hand_side"], gt["finger_pair"])
        assert np.abs(_quat_to_R(q) - R).max() < 1e-5
        assert np.isclose(np.linalg.det(R), 1.0)
        # the palm normal points from the palm towards the object
        palm = J[[0, 5, 9, 13, 17]].mean(axis=0)
        to_obj = np.asarray(gt["contact_midpoint_xyz"]) - palm
        assert n_palm @ to_obj / np.linalg.norm(to_obj) > 0.3


def test_palm_normal_convention_both_sides():
    """Right and left hands of the model: the conventions' palm normal is the palm side."""
    from tests.cleanroom import hand as H
    for side in ("right", "left"):
        shape = H.HandShape(1.0, side)
        others = {f: H.curl_pose(0.5) for f in H.FINGERS}
        for c in (0.2, 0.8):
            J = H.local_joints(shape, H.pinch_pose("index", c, others))
            n = np.cross(J[5] - J[0], J[17] - J[0])
            n = n / np.linalg.norm(n) * (-1 if side == "left" else 1)
            # fingers curl towards the palm: the fingertips lie on the palm side
            tips = J[[8, 12, 16, 20]].mean(axis=0) - J[[5, 9, 13, 17]].mean(axis=0)
            assert n @ tips > 0
            # local palm side is -Z
            assert n @ np.array([0, 0, -1.0]) > 0.9


def test_same_seed_same_bytes(clips, tmp_path):
    out, names, plans = clips
    set_name, seed, idx = CLIPS[0]
    again = G.generate(str(tmp_path), 1, seed, set_name, SIZE, start=idx, verbose=False)
    assert again == names[:1]
    for ext in (".mp4", ".json", ".depth.npz", ".gt.json", ".mask0.png", ".masks.npz"):
        with open(os.path.join(out, names[0] + ext), "rb") as f1, open(os.path.join(tmp_path, names[0] + ext), "rb") as f2:
            assert f1.read() == f2.read(), ext
