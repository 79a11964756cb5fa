"""The synthetic generator: files and formats, determinism, and the ground truth's geometry.

Clips are small (160x120, 34 frames) so the module runs in a few seconds. The conventions'
formulas (projection, palm normal, gripper frame F) are re-implemented here on purpose.
"""
from __future__ import annotations

import json
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from human2afford.synth import generate, make_clip
from human2afford.synth import scene as sc
from human2afford.synth.hand import CHAIN, HandModel, pair_frame_local
from human2afford.synth.primitives import Box, Capsule, Cylinder
from human2afford.synth.rigid import random_rotation
from human2afford.synth.writer import SINKS

SEED, SIZE, FRAMES, CLIPS = 3, (160, 120), 34, 3
TIPS = {"thumb": 4, "index": 8, "middle": 12}
PAIR = {"thumb-index": ("thumb", "index"), "thumb-middle": ("thumb", "middle"),
        "index-middle": ("index", "middle")}


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("synth")
    paths = generate(d, CLIPS, SEED, SIZE, frames=FRAMES)
    assert paths == [d / f"clip_{i:04d}.mp4" for i in range(CLIPS)]
    return d


@pytest.fixture(scope="module")
def clips():
    return [make_clip(SEED, i, SIZE, FRAMES) for i in range(CLIPS)]


def load(out: Path, i: int):
    name = out / f"clip_{i:04d}"
    side = json.loads(name.with_suffix(".json").read_text())
    gt = json.loads(Path(f"{name}.gt.json").read_text())
    depth = np.load(f"{name}.depth.npz")["depth"]
    mask = cv2.imread(f"{name}.mask0.png", cv2.IMREAD_UNCHANGED)
    return side, gt, depth, mask


def decode(path: Path) -> np.ndarray:
    with av.open(str(path)) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])


def conventions_palm_normal(J, side):
    n = np.cross(J[5] - J[0], J[17] - J[0])
    n = n / np.linalg.norm(n)
    return n if side == "right" else -n


def conventions_F(tip_a, tip_b, n):
    y = (tip_b - tip_a) / np.linalg.norm(tip_b - tip_a)
    z = n - (n @ y) * y
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z], axis=1)


def quat_to_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_files_shapes_and_keys(out):
    w, h = SIZE
    for i in range(CLIPS):
        side, gt, depth, mask = load(out, i)
        video = decode(out / f"clip_{i:04d}.mp4")
        frames = gt["frames"]
        assert video.shape == (frames, h, w, 3)
        assert depth.shape == (frames, h, w) and depth.dtype == np.uint16
        assert 0.002 < (depth == 0).mean() < 0.05  # a few holes, no more
        assert mask.shape == (h, w) and mask.dtype == np.uint8 and set(np.unique(mask)) == {0, 255}
        assert set(side) == {"intrinsics", "instruction", "action", "object", "depth", "hands"}
        k = side["intrinsics"]
        assert 0.9 * w <= k["fx"] == k["fy"] <= 1.1 * w and (k["cx"], k["cy"]) == ((w - 1) / 2, (h - 1) / 2)
        assert side["depth"] == f"clip_{i:04d}.depth.npz" and side["instruction"].startswith(side["action"])
        assert {"contact_frame", "contact_uv", "contact_xyz", "contact_quat_wxyz", "finger_pair",
                "object_mask_frame0", "hand_side", "approach", "fingertips_uv_contact"} <= set(gt)
        assert gt["object_mask_frame0"] == f"clip_{i:04d}.mask0.png"
        assert gt["finger_pair"] in PAIR and gt["hand_side"] in ("left", "right")
        assert ("uv_frame" in gt) == gt["camera_jitter"]
        seen = [e["frame"] for e in side["hands"]]
        assert seen == sorted(set(seen)) and gt["contact_frame"] in seen and seen[-1] < frames
        for e in side["hands"]:
            assert e["side"] == gt["hand_side"]
            assert np.shape(e["joints_cam"]) == (21, 3) and np.shape(e["joints_uv"]) == (21, 2)


def test_deterministic_and_clips_differ(out, tmp_path):
    again = generate(tmp_path, 2, SEED, SIZE, frames=FRAMES)
    for i, mp4 in enumerate(again):
        for suffix in (".json", ".gt.json", ".depth.npz", ".mask0.png"):
            a = (out / f"clip_{i:04d}{suffix}").read_bytes()
            assert a == (tmp_path / f"clip_{i:04d}{suffix}").read_bytes(), suffix
        assert mp4.read_bytes() == (out / mp4.name).read_bytes()
    gts = [load(out, i)[1] for i in range(CLIPS)]
    assert len({json.dumps(g["contact_uv"]) for g in gts}) == CLIPS


def test_h264_bytes_are_the_same_every_time(tmp_path):
    """The same frames give the same mp4 bytes in every encode (libx264's SIMD code did not: about
    one encode in three of these frames differed). A textured pattern that moves, at 320x240,
    so that motion search and rate control have work to do."""
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (0, 0), 3)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    frames = [texture[2 * t:2 * t + 240, 3 * t:3 * t + 320].copy() for t in range(40)]
    for t, f in enumerate(frames):
        cv2.circle(f, (40 + 5 * t, 120), 30, (255, 40, 40), -1)
    encodes = set()
    for k in range(8):
        sink = SINKS["mp4"](tmp_path, f"c{k}", (320, 240), len(frames), with_depth=False)
        for t, f in enumerate(frames):
            sink.write(t, f, np.zeros((240, 320), np.uint16), None)
        sink.close()
        encodes.add((tmp_path / f"c{k}.mp4").read_bytes())
    assert len(encodes) == 1


def test_sidecar_joints_project_to_joints_uv(out):
    for i in range(CLIPS):
        side = load(out, i)[0]
        k = side["intrinsics"]
        for e in side["hands"]:
            J = np.array(e["joints_cam"])
            uv = np.stack([k["fx"] * J[:, 0] / J[:, 2] + k["cx"], k["fy"] * J[:, 1] / J[:, 2] + k["cy"]], 1)
            assert np.abs(uv - np.array(e["joints_uv"])).max() < 0.01


def test_sidecar_matches_the_model(out, clips):
    for i, clip in enumerate(clips):
        side, gt, _, _ = load(out, i)
        c = gt["contact_frame"]
        assert c == clip.timeline.contact and gt["finger_pair"] == clip.pair
        entry = next(e for e in side["hands"] if e["frame"] == c)
        assert np.abs(np.array(entry["joints_cam"]) - clip.joints_cam(c)).max() < 1e-5


def test_tips_touch_opposite_sides_and_others_stay_away(clips):
    for clip in clips:
        c = clip.timeline.contact
        fa, fb = PAIR[clip.pair]
        tips = clip.joints[c][[TIPS[fa], TIPS[fb]]]
        dist = clip.target_sdf(c, tips)
        assert np.abs(dist - clip.model.radius).max() < 0.002
        # opposite sides: the surface points under the tips lie between the two tip centres
        mid = tips.mean(0)
        assert clip.target_sdf(c, mid[None])[0] < 0
        assert np.linalg.norm(tips[1] - tips[0]) > 2 * clip.model.radius + 0.029
        others = [f for f in TIPS if f not in (fa, fb)]
        far = [j for f in others for j in CHAIN[f][1:]]
        for t in range(clip.timeline.lift_start):
            assert clip.target_sdf(t, clip.joints[t][far]).min() >= 0.03


def test_sensor_depth_at_visible_tips(out, clips):
    """Where a pair tip's pixel sees that tip's sphere, the sensor reads its depth (or a hole)."""
    checked = 0
    for i, clip in enumerate(clips):
        _, gt, depth, _ = load(out, i)
        c = gt["contact_frame"]
        cam = clip.cameras[c]
        fx, fy, cx, cy = cam.K
        ideal = clip.render(c)[1]
        for f in PAIR[clip.pair]:
            p = clip.joints_cam(c)[TIPS[f]]
            u, v = np.round([fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy]).astype(int)
            ray = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
            # sphere of the tip: |s * ray - p| = r, nearest root s (= depth, ray has z = 1)
            a, b, q = ray @ ray, -2 * ray @ p, p @ p - clip.model.radius ** 2
            s = (-b - np.sqrt(max(b * b - 4 * a * q, 0))) / (2 * a)
            if abs(ideal[v, u] - s) > 1e-3:
                continue  # hidden behind the object or another finger
            checked += 1
            assert depth[c, v, u] == 0 or abs(depth[c, v, u] / 1000 - s) <= 0.0011
    assert checked >= 1


def test_mask0_is_the_moving_things_id_buffer(out, clips):
    """mask0: what moves with the grasp (the target, a drawer front) seen in frame 0 without the hand."""
    for i, clip in enumerate(clips):
        mask = load(out, i)[3]
        ids = clip.id_layer(0, hand=False).ids
        assert np.array_equal(mask > 0, np.isin(ids, (sc.TARGET, sc.MOVER)))
        assert np.any(ids == sc.TARGET)


def test_phases(clips):
    for clip in clips:
        tl = clip.timeline
        c, lift = tl.contact, tl.lift_start
        assert lift - c >= 4 and tl.frames - lift >= 10 and 6 <= tl.close <= 10
        hold = clip.joints[c:lift]
        assert np.array_equal(hold, np.broadcast_to(hold[0], hold.shape))
        assert np.abs(clip.joints[c - 1] - clip.joints[c]).max() > 1e-4  # fingers still closing
        assert not np.any(clip.offsets[:lift]) and np.all(np.linalg.norm(clip.offsets[lift:], axis=1) > 0)
        moved = clip.joints[lift:] - clip.joints[lift - 1]
        assert np.allclose(moved, (clip.offsets[lift:])[:, None, :])  # hand and object together
        for t in range(10 if clip.path == "far" else 1):  # a hand from afar, or one already near
            hand = clip.id_layer(t, scene=False).ids > 0
            assert not np.any(hand & (clip.id_layer(t, hand=False).ids == sc.TARGET))


@pytest.mark.parametrize("side", ["right", "left"])
def test_palm_normal_formula_matches_the_model(side):
    rng = np.random.default_rng(0)
    model = HandModel(side, 1.0, 0.008, 0.012)
    for pair in PAIR:
        g, y = pair_frame_local(model, pair, rng)
        d = 0.05 if pair == "index-middle" else 0.07
        J = model.pose(pair, (g - d / 2 * y, g + d / 2 * y), "curled")
        R = random_rotation(rng, np.pi)
        Jw = J @ R.T + rng.normal(size=3)
        intended = R @ np.array([0, 0, 1.0])  # the model's palmar axis
        n = conventions_palm_normal(Jw, side)
        assert np.degrees(np.arccos(np.clip(n @ intended, -1, 1))) < 5
        # "out of the palm": the fingertips curl to the side the normal points to
        assert (Jw[[8, 12, 16, 20]].mean(0) - Jw[[0, 5, 9, 13, 17]].mean(0)) @ n > 0


def test_gt_quaternion_is_F_of_the_tips_and_palm(out, clips):
    for i, clip in enumerate(clips):
        side, gt, _, _ = load(out, i)
        q = np.array(gt["contact_quat_wxyz"])
        assert abs(np.linalg.norm(q) - 1) < 1e-6 and q[0] >= 0
        entry = next(e for e in side["hands"] if e["frame"] == gt["contact_frame"])
        J = np.array(entry["joints_cam"])
        fa, fb = PAIR[gt["finger_pair"]]
        R = conventions_F(J[TIPS[fa]], J[TIPS[fb]], conventions_palm_normal(J, gt["hand_side"]))
        assert np.abs(quat_to_matrix(q) - R).max() < 1e-4
        mid = 0.5 * (J[TIPS[fa]] + J[TIPS[fb]])
        k = side["intrinsics"]
        uv = [k["fx"] * mid[0] / mid[2] + k["cx"], k["fy"] * mid[1] / mid[2] + k["cy"]]
        assert np.allclose(gt["contact_uv"], uv, atol=0.01)


def test_contact_xyz_is_the_visible_target_surface(out, clips):
    for i, clip in enumerate(clips):
        side, gt, _, _ = load(out, i)
        k = side["intrinsics"]
        (u, v), (x, y, z) = gt["contact_uv"], gt["contact_xyz"]
        assert np.allclose([x, y], [(u - k["cx"]) * z / k["fx"], (v - k["cy"]) * z / k["fy"]], atol=1e-5)
        depth, obj = clip.cast(gt["contact_frame"], np.array([u, v]))
        assert obj == sc.TARGET and abs(depth - z) < 1e-5
        assert z < gt["grasp_centre_cam"][2]  # the surface is in front of the grasp centre


def test_primitives_hits_lie_on_their_surfaces():
    rng = np.random.default_rng(1)
    R = random_rotation(rng, np.pi)
    prims = [Box(1, (), np.array([0.0, 0.0, 0.5]), R, np.array([0.05, 0.03, 0.02])),
             Cylinder(1, (), np.array([0.01, 0.0, 0.5]), R, 0.03, 0.05),
             Capsule(1, (), np.array([-0.05, 0.0, 0.45]), np.array([0.05, 0.02, 0.55]), 0.02)]
    o = np.zeros(3)
    d = rng.normal([0, 0, 1], 0.08, (4000, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for prim in prims:
        t = prim.hit(o, d)
        ok = np.isfinite(t)
        assert 100 < ok.sum() < len(d)
        p = t[ok, None] * d[ok]
        assert np.abs(prim.sdf(p)).max() < 1e-5
        n = prim.surface(o, d[ok], t[ok])[0]
        eps = 1e-4
        assert np.all(prim.sdf(p + eps * n) > 0) and np.all((n * d[ok]).sum(1) < 0)


def test_joint_noise_touches_only_the_sidecar_joints(out, tmp_path):
    noisy = generate(tmp_path, 1, SEED, SIZE, frames=FRAMES, joint_noise=(0.002, 1.0))[0]
    stem = noisy.with_suffix("")
    assert (out / "clip_0000.gt.json").read_bytes() == stem.with_suffix(".gt.json").read_bytes()
    assert np.array_equal(decode(noisy), decode(out / "clip_0000.mp4"))
    clean = json.loads((out / "clip_0000.json").read_text())["hands"]
    dirty = json.loads(stem.with_suffix(".json").read_text())["hands"]
    assert [h["frame"] for h in clean] == [h["frame"] for h in dirty]
    d_cam = np.concatenate([np.subtract(b["joints_cam"], a["joints_cam"]).ravel() for a, b in zip(clean, dirty)])
    assert 0.0015 < d_cam.std() < 0.0025 and abs(d_cam.mean()) < 0.0005  # ~N(0, 2 mm)


def test_mcap_format_is_the_same_clip_as_a_ros2_rgbd_recording(out, tmp_path):
    from human2afford import mcap_io

    paths = generate(tmp_path, 1, SEED, SIZE, frames=FRAMES, fmt="mcap")
    assert paths == [tmp_path / "clip_0000.mcap"]
    assert not (tmp_path / "clip_0000.depth.npz").exists() and not (tmp_path / "clip_0000.mp4").exists()
    side, side_mp4 = (json.loads((d / "clip_0000.json").read_text()) for d in (tmp_path, out))
    assert "depth" not in side and "intrinsics" not in side  # both come from the recording
    assert side["hands"] == side_mp4["hands"]
    assert (tmp_path / "clip_0000.gt.json").read_text() == (out / "clip_0000.gt.json").read_text()
    open_ = lambda uri: open(uri, "rb")  # noqa: E731
    info = mcap_io.describe(open_, [str(paths[0])])
    k = side_mp4["intrinsics"]
    assert (info.num_frames, (info.width, info.height), info.depth_matched) == (FRAMES, SIZE, FRAMES)
    assert info.intrinsics == pytest.approx((k["fx"], k["fy"], k["cx"], k["cy"]), abs=1e-3)
    want = np.load(out / "clip_0000.depth.npz")["depth"]
    got = dict(mcap_io.iter_depth(open_, [str(paths[0])], info.color_topic, info.depth_topic, range(FRAMES),
                                  (SIZE[1], SIZE[0]), 0.015))
    assert all(np.array_equal(np.rint(got[t] * 1000).astype(np.uint16), want[t]) for t in range(FRAMES))
    with av.open(str(out / "clip_0000.mp4")) as c:
        mp4_frame = next(c.decode(video=0)).to_ndarray(format="rgb24")
    (_, rgb), = mcap_io.iter_rgb(open_, [str(paths[0])], info.color_topic, [0])
    assert np.abs(rgb.astype(int) - mp4_frame.astype(int)).mean() < 4  # same render, two lossy codecs
