"""Writing a clip: NAME.mp4 (H.264), NAME.json (sidecar), NAME.depth.npz, NAME.gt.json, NAME.mask0.png,
NAME.masks.npz;
or, with ``fmt="mcap"``, NAME.mcap (a ROS 2 RGB-D recording) in place of the mp4 and the depth.npz.

Formats follow docs/format.md (camera frame OpenCV, metres, pixels with integer centres):
- sidecar: intrinsics, instruction, action, object, depth (file name), hands (one entry per frame
  with any hand pixel visible: frame, side, joints_cam (21, 3) m, joints_uv (21, 2) px);
- depth.npz: `depth` (T, H, W) uint16 millimetres, 0 = hole (sensor-like: hand and arm included);
- gt.json: see `ground_truth`;
- mask0.png: 8-bit 0/255, the visible pixels in frame 0 (without the hand) of the rigid thing
  that moves with the grasp: the object, a drawer front or a cabinet door with its handle bar, a
  pot's lid with its knob or handle (not the pot);
- masks.npz: `masks` (T, H, W) bool, the same thing's visible pixels in every frame, where the
  hand and arm hide them too (what a mask of I_p can show; gt.json's `object_masks`).
"""
from __future__ import annotations

import json
from pathlib import Path

import av
import cv2
import numpy as np

from . import scene as sc
from .clip import Clip
from .hand import PAIRS, TIP
from .render import sensor_depth
from .rigid import gripper_frame, palm_normal, quat_wxyz

FPS = 30
INSTRUCTIONS = {"box": "pick up the box", "can": "pick up the can", "bottle": "pick up the bottle",
                "mug": "pick up the mug", "drawer handle": "open the drawer", "pan": "pick up the pan",
                "cabinet door": "open the cabinet door", "pot lid": "lift the lid off the pot"}
OBJECT_KIND = {"drawer handle": "drawer", "pot lid": "lid"}  # gt.json's object_kind: the category, a drawer by name
NAMED_PARTS = ("handle", "knob")  # the instruction names these grasped parts ("... by its knob")


def _r(x, nd: int):
    """Nested rounding for stable, compact JSON."""
    return np.round(np.asarray(x, float), nd).tolist()


EPOCH_NS = 1_700_000_000 * 10**9  # recordings carry wall-clock-like log times
DEPTH_DELAY_NS = 3_000_000  # the depth message of a frame is logged 3 ms after its colour one, as a real sensor's


# One encoder thread is not enough for byte-identical H.264 per seed: libx264's SIMD code wrote
# different bytes for the same frames from one encode to the next (2 to 8 of 8 encodes of a clip's 60
# frames differed, decoded pixels up to 48 levels apart; without macroblock-tree rate control it
# did not happen), and its output differs from its plain C code's, so it would also depend on the
# CPU's instruction set. The plain C code (asm=0) gave the same bytes in every encode, at 3.5x the
# encode time: 2.1 against 0.6 s for a 480x360 clip of 60 frames, which takes ~4 s to render.
X264_OPTIONS = {"crf": "18", "preset": "fast", "threads": "1", "x264-params": "asm=0"}


class _Mp4Sink:
    """NAME.mp4 (H.264) and NAME.depth.npz (uint16 mm, written at the end)."""

    sidecar_leaves_out: tuple[str, ...] = ()

    def __init__(self, out_dir: Path, name: str, size: tuple[int, int], frames: int, with_depth: bool = True, **_):
        w, h = size
        self.path, self.depth_path = out_dir / f"{name}.mp4", out_dir / f"{name}.depth.npz"
        self.with_depth = with_depth
        self.sidecar_leaves_out = () if with_depth else ("depth",)
        self.depth = np.zeros((frames, h, w), np.uint16)
        self.container = av.open(str(self.path), "w")
        self.stream = self.container.add_stream("libx264", rate=FPS, options=X264_OPTIONS)
        self.stream.width, self.stream.height, self.stream.pix_fmt = w, h, "yuv420p"

    def write(self, t: int, rgb: np.ndarray, depth_mm: np.ndarray, K) -> None:
        self.container.mux(self.stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")))
        self.depth[t] = depth_mm

    def close(self) -> None:
        self.container.mux(self.stream.encode(None))
        self.container.close()
        if self.with_depth:
            np.savez_compressed(self.depth_path, depth=self.depth)


class _McapSink:
    """NAME.mcap: a ROS 2 RGB-D recording (colour, aligned depth, CameraInfo per frame)."""

    sidecar_leaves_out = ("depth", "intrinsics")  # the recording carries both

    def __init__(self, out_dir: Path, name: str, size: tuple[int, int], frames: int, color: str, depth: str,
                 with_depth: bool = True):
        from human2afford.mcap_io import RgbdRecordingWriter
        self.path, self.size, self.with_depth = out_dir / f"{name}.mcap", size, with_depth
        self.file = open(self.path, "wb")
        self.writer = RgbdRecordingWriter(self.file, color=color, depth=depth)

    def write(self, t: int, rgb: np.ndarray, depth_mm: np.ndarray, K) -> None:
        t_ns = EPOCH_NS + t * 10**9 // FPS
        self.writer.write_color(t_ns, rgb)
        self.writer.write_camera_info(t_ns, self.size, K)
        if self.with_depth:
            self.writer.write_depth(t_ns + DEPTH_DELAY_NS, depth_mm)

    def close(self) -> None:
        self.writer.finish()
        self.file.close()


SINKS = {"mp4": _Mp4Sink, "mcap": _McapSink}


def write_clip(clip: Clip, out_dir: Path, name: str, joint_noise: tuple[float, float] = (0.0, 0.0),
               noise_rng: np.random.Generator | None = None, fmt: str = "mp4",
               mcap_color: str = "jpeg", mcap_depth: str = "16UC1", depth: bool = True) -> Path:
    """Render and write all files of `clip` as `out_dir/name.*`; returns the clip's path.

    fmt: "mp4" (video + sidecar depth .npz) or "mcap" (a ROS 2 RGB-D recording, `mcap_color`
    "jpeg" CompressedImage or "rgb8" Image, `mcap_depth` "16UC1" mm or "32FC1" m, CameraInfo;
    the sidecar then has no `depth` and no `intrinsics`: both come from the recording). The
    rendering is the same for both (same random draws), only the encoding differs.
    joint_noise: (metres, pixels) standard deviations of Gaussian noise added to the sidecar's
    3-D and 2-D joints, as estimated or hand-labelled joints carry; the ground truth stays exact.
    depth: False writes no depth (no .npz, no sidecar ``depth`` key, no depth topic); sensor noise
    is still drawn, so every other file is the same as with depth."""
    if fmt not in SINKS:
        raise ValueError(f"format must be one of {', '.join(SINKS)}, not {fmt!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    w, h = clip.cameras[0].size
    holes = clip.rng.uniform(0.006, 0.014)
    edges = 0.0 if clip.rng.random() < 0.3 else clip.rng.uniform(0.3, 0.7)
    hands, masks = [], np.zeros((clip.frames, h, w), bool)
    sink = SINKS[fmt](out_dir, name, (w, h), clip.frames, color=mcap_color, depth=mcap_depth, with_depth=depth)
    try:
        for t in range(clip.frames):
            rgb, z, ids = clip.render(t)
            sink.write(t, rgb, sensor_depth(z, clip.rng, edges, holes), clip.cameras[t].K)
            masks[t] = np.isin(ids, sc.MASK_IDS)
            if np.any(ids == sc.HAND):
                hands.append(hand_entry(clip, t, joint_noise, noise_rng))
            clip.forget(t)
    finally:
        sink.close()
    cv2.imwrite(str(out_dir / f"{name}.mask0.png"), clip.mask0().astype(np.uint8) * 255)
    np.savez_compressed(out_dir / f"{name}.masks.npz", masks=masks)
    side = {k: v for k, v in sidecar(clip, name, hands).items() if k not in sink.sidecar_leaves_out}
    _dump(out_dir / f"{name}.json", side)
    _dump(out_dir / f"{name}.gt.json", ground_truth(clip, name, {"hole_fraction": holes,
                                                                 "edge_dropout": edges}))
    return sink.path


def _round_or_none(x: float | None, nd: int) -> float | None:
    return None if x is None else round(x, nd)


def _dump(path: Path, obj: dict) -> None:
    path.write_text(json.dumps(obj, indent=1) + "\n")


def hand_entry(clip: Clip, t: int, joint_noise: tuple[float, float] = (0.0, 0.0),
               noise_rng: np.random.Generator | None = None) -> dict:
    """The sidecar's hand record of frame t (camera frame of that frame); with `joint_noise`,
    the 3-D joints are perturbed and the 2-D ones are their projections, perturbed again."""
    J = clip.joints_cam(t)
    sigma_m, sigma_px = joint_noise
    if (sigma_m > 0 or sigma_px > 0) and noise_rng is not None:
        J = J + noise_rng.normal(0.0, sigma_m, J.shape)
    fx, fy, cx, cy = clip.cameras[t].K
    uv = np.stack([fx * J[:, 0] / J[:, 2] + cx, fy * J[:, 1] / J[:, 2] + cy], 1)
    if sigma_px > 0 and noise_rng is not None:
        uv = uv + noise_rng.normal(0.0, sigma_px, uv.shape)
    return {"frame": t, "side": clip.side, "joints_cam": _r(J, 6), "joints_uv": _r(uv, 3)}


def sidecar(clip: Clip, name: str, hands: list[dict]) -> dict:
    fx, fy, cx, cy = clip.cameras[0].K
    category = clip.scene.target.category
    instruction = INSTRUCTIONS[category]
    if clip.grasp.part in NAMED_PARTS:
        instruction += f" by its {clip.grasp.part}"
    return {"intrinsics": {"fx": round(fx, 4), "fy": round(fy, 4), "cx": cx, "cy": cy},
            "instruction": instruction, "action": instruction.split(" the ")[0],
            "object": category, "depth": f"{name}.depth.npz", "hands": hands}


def ground_truth(clip: Clip, name: str, holes: dict) -> dict:
    """gt.json: contact_frame (first hold frame), contact_uv (projection of the midpoint of the
    pair's tip joints there), contact_xyz (back-projection of contact_uv with the hand-free depth
    of that frame: the visible target surface), contact_quat_wxyz (F(tips, palm normal) in that
    frame's camera), finger_pair, the mask name, and descriptive extras."""
    tl, c = clip.timeline, clip.timeline.contact
    cam = clip.cameras[c]
    fx, fy, cx, cy = cam.K
    J = clip.joints_cam(c)
    fa, fb = PAIRS[clip.pair]
    centre = 0.5 * (J[TIP[fa]] + J[TIP[fb]])
    uv = np.array([fx * centre[0] / centre[2] + cx, fy * centre[1] / centre[2] + cy])
    z, _ = clip.cast(c, uv)
    xyz = [(uv[0] - cx) * z / fx, (uv[1] - cy) * z / fy, z]
    R = gripper_frame(J[TIP[fa]], J[TIP[fb]], palm_normal(J, clip.side))
    tips = {f: J[TIP[f]] for f in ("thumb", "index", "middle")}
    gt = {"contact_frame": c, "contact_uv": _r(uv, 3), "contact_xyz": _r(xyz, 6),
          "contact_quat_wxyz": _r(quat_wxyz(R), 8), "finger_pair": clip.pair,
          "object_mask_frame0": f"{name}.mask0.png", "object_masks": f"{name}.masks.npz",
          "hand_side": clip.side, "object": clip.scene.target.category,
          "object_shape": clip.scene.target.shape, "grasp_part": clip.grasp.part,
          "object_kind": OBJECT_KIND.get(clip.scene.target.category, clip.scene.target.category),
          "functional_part": clip.grasp.part != "body",
          "approach": clip.grasp.approach, "hand_path": clip.path,
          "passes_over": any(p.obj == sc.ON_THE_WAY for p in clip.scene.distractors),
          "on_the_way_clearance_m": _round_or_none(clip.clearance(sc.ON_THE_WAY), 4),
          "same_kind_objects": clip.scene.twins, "camera_jitter": clip.jitter,
          "nonpair_posture": "thumb away" if clip.pair == "index-middle" else clip.posture,
          "fingertips_uv_contact": {f: _r([fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy], 3)
                                    for f, p in tips.items()},
          "fingertips_cam_contact": {f: _r(p, 6) for f, p in tips.items()},
          "grasp_centre_cam": _r(centre, 6), "finger_radius_m": round(clip.model.radius, 6),
          "grasp_width_m": round(clip.grasp.d - 2 * clip.model.radius, 6),
          "frames": tl.frames, "phases": tl.phases(), "lift_start_frame": tl.lift_start,
          "depth_holes": {k: round(v, 4) for k, v in holes.items()}}
    if clip.jitter:
        gt["uv_frame"] = c
        # per frame, in the nominal camera's frame: the oracle stand-ins follow scene points with them
        gt["camera_poses"] = [{"R_wc": _r(cam_t.R_wc.ravel(), 8), "C": _r(cam_t.C, 6)} for cam_t in clip.cameras]
    return gt
