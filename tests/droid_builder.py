"""DROID-format episodes with known ground truth, written by the tests (no real DROID episode is
public in a form the tests can carry).

A scene in the robot base frame: a textured table top (z = 0), a textured box on it, and a
parallel-jaw gripper (body and two fingers) that approaches the box, closes on it and lifts it.
Every frame is ray cast exactly (per pixel, numpy) from the camera's pose: the left eye for
``<serial>.mp4``, the left and the right eye (``baseline`` to the right) side by side for
``<serial>-stereo.mp4``. The trajectory is written as DROID does (``trajectory.h5``: flange pose
with scipy's euler "xyz", gripper 0 open .. 1 closed, per-step camera extrinsics, intrinsics,
movement_enabled), so the ground truth here is computed independently of the converter (scipy
rotations, the conventions' definitions).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import av
import numpy as np
from scipy.spatial.transform import Rotation

MAX_OPENING = 0.085
TCP_OFFSET = 0.15
BOX_HALF = np.array([0.025, 0.025, 0.04])  # the grasped box: 5 x 5 x 8 cm


def zed2_k(width: int, height: int) -> tuple[float, float, float, float]:
    """The ZED 2 at HD720 (fx = fy = 530 px, centred) scaled to width x height."""
    sx, sy = width / 1280, height / 720
    return 530.0 * sx, 530.0 * sy, (639.5 + 0.5) * sx - 0.5, (359.5 + 0.5) * sy - 0.5


def pose6(t: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """DROID's 6-vector: position and scipy ``as_euler("xyz")``."""
    return np.concatenate([t, Rotation.from_matrix(rot).as_euler("xyz")])


def matrix6(p) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xyz", p[3:6]).as_matrix()
    t[:3, 3] = p[:3]
    return t


def _texture(seed: int, base: tuple[int, int, int], n: int = 128) -> np.ndarray:
    """(n, n, 3) uint8 blotchy texture around a base colour (stereo needs texture to match)."""
    import cv2

    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 1.2)
    noise = noise / (np.abs(noise).max() + 1e-6)
    img = np.clip(np.asarray(base, np.float32)[None, None] * (1 + 0.45 * noise[..., None]), 0, 255)
    return img.astype(np.uint8)


@dataclass
class Box:
    """An oriented box: centre (3,), R (3, 3) box-to-base, half extents (3,), texture, texel (m)."""

    centre: np.ndarray
    rot: np.ndarray
    half: np.ndarray
    texture: np.ndarray
    texel: float = 0.004
    label: int = 0


def _hit_box(origin: np.ndarray, dirs: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """Slab test in the box frame: (N,) distance (inf = miss) and (N, 3) local hit points."""
    o = (origin - box.centre) @ box.rot
    d = dirs @ box.rot
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-box.half - o) / d
        t2 = (box.half - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmin > 1e-4)
    t = np.where(hit, tmin, np.inf)
    return t, o + d * np.where(hit, tmin, 0)[:, None]


def _shade(box: Box, local: np.ndarray) -> np.ndarray:
    """(N, 3) colours: the texture on the two coordinates of the face each point lies on."""
    face = np.argmax(np.abs(local) / box.half, axis=1)
    a = np.where(face == 0, local[:, 1], local[:, 0])
    b = np.where(face == 2, local[:, 1], local[:, 2])
    n = box.texture.shape[0]
    ia = np.floor(a / box.texel).astype(int) % n
    ib = np.floor(b / box.texel).astype(int) % n
    shade = np.array([1.0, 0.85, 0.7])[face][:, None]
    return box.texture[ib, ia] * shade


class Renderer:
    """Ray casts the table and boxes for one camera (intrinsics ``k`` at ``size``)."""

    def __init__(self, k, size: tuple[int, int]):
        self.k, self.size = k, size
        w, h = size
        fx, fy, cx, cy = k
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1).reshape(-1, 3)
        self.rays_cam = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        self.table_tex = _texture(1, (150, 120, 90), 256)
        self._tables: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def _table(self, t_base_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) colours and (N,) ray distances of the table top (inf where not hit); cached per
        pose, since an exterior camera does not move."""
        key = t_base_cam.tobytes()
        if key not in self._tables:
            origin = t_base_cam[:3, 3]
            dirs = self.rays_cam @ t_base_cam[:3, :3].T
            colour = np.full((len(dirs), 3), 60.0)
            depth = np.full(len(dirs), np.inf)
            with np.errstate(divide="ignore", invalid="ignore"):
                t_table = -origin[2] / dirs[:, 2]
            on = (t_table > 0) & np.isfinite(t_table)
            pts = origin + dirs * np.where(on, t_table, 0)[:, None]
            on &= (np.abs(pts[:, 0] - 0.5) < 0.6) & (np.abs(pts[:, 1]) < 0.7)
            n = self.table_tex.shape[0]
            ix = np.floor(pts[:, 0] / 0.004).astype(int) % n
            iy = np.floor(pts[:, 1] / 0.004).astype(int) % n
            colour[on] = self.table_tex[iy[on], ix[on]]
            depth[on] = t_table[on]
            if len(self._tables) > 4:
                self._tables.clear()
            self._tables[key] = (colour, depth)
        colour, depth = self._tables[key]
        return colour.copy(), depth.copy()

    def _pixels_of(self, t_base_cam: np.ndarray, box: Box) -> np.ndarray:
        """Indices of the pixels the box can cover: its projected corners' bounding rectangle."""
        w, h = self.size
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * box.half
        cam = (box.centre + corners @ box.rot.T - t_base_cam[:3, 3]) @ t_base_cam[:3, :3]
        if (cam[:, 2] <= 0.01).any():
            return np.arange(w * h)
        fx, fy, cx, cy = self.k
        u = fx * cam[:, 0] / cam[:, 2] + cx
        v = fy * cam[:, 1] / cam[:, 2] + cy
        u0, u1 = int(max(0, np.floor(u.min()) - 1)), int(min(w, np.ceil(u.max()) + 2))
        v0, v1 = int(max(0, np.floor(v.min()) - 1)), int(min(h, np.ceil(v.max()) + 2))
        if u0 >= u1 or v0 >= v1:
            return np.zeros(0, int)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        return (vv * w + uu).reshape(-1)

    def render(self, t_base_cam: np.ndarray, boxes: list[Box]) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB and (H, W) int labels (0 background/table, else ``Box.label``)."""
        w, h = self.size
        colour, depth = self._table(t_base_cam)
        labels = np.zeros(len(depth), int)
        origin = t_base_cam[:3, 3]
        for box in boxes:
            idx = self._pixels_of(t_base_cam, box)
            if not len(idx):
                continue
            t, local = _hit_box(origin, self.rays_cam[idx] @ t_base_cam[:3, :3].T, box)
            nearer = t < depth[idx]
            sel = idx[nearer]
            colour[sel] = _shade(box, local[nearer])
            depth[sel] = t[nearer]
            labels[sel] = box.label
        self.last_depth_z = np.where(np.isfinite(depth), depth * self.rays_cam[:, 2], 0.0).reshape(h, w)
        return colour.reshape(h, w, 3).astype(np.uint8), labels.reshape(h, w)


@dataclass
class Trajectory:
    """Per step: flange pose (N, 4, 4), gripper (N,), and whether the box is held."""

    flange: np.ndarray
    gripper: np.ndarray
    held: np.ndarray
    grasp_point: np.ndarray
    contact_step: int
    box_rot: np.ndarray


def approach_rotation(tilt_deg: float, yaw_deg: float) -> np.ndarray:
    """R_base_from_gripper: closing line y = base +y turned by ``yaw`` about z, approach z = down
    tilted by ``tilt`` towards +x (the conventions' gripper frame: x = y cross z)."""
    yaw = np.radians(yaw_deg)
    y = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    x_h = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    tilt = np.radians(tilt_deg)
    z = np.sin(tilt) * x_h + np.cos(tilt) * np.array([0, 0, -1.0])
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def grasp_trajectory(steps: int = 48, close_at: int = 30, centre=(0.45, 0.0), tilt_deg: float = 15.0,
                     yaw_deg: float = 10.0, empty: bool = False) -> Trajectory:
    """Approach from above (orientation turning on the way), close on the box, lift."""
    box_yaw = yaw_deg
    grasp = np.array([centre[0], centre[1], 0.05])
    rot_c = approach_rotation(tilt_deg, yaw_deg)
    rot_0 = approach_rotation(tilt_deg - 10, yaw_deg - 25)
    start = grasp + np.array([-0.10, 0.06, 0.25])
    width = 2 * BOX_HALF[1]
    closed = 1.0 if empty else 1 - width / MAX_OPENING
    flange, grip, held = [], [], []
    for s in range(steps):
        if s < close_at:
            a = s / (close_at - 1)
            tcp = start + (grasp - start) * a
            rot = Rotation.from_matrix(rot_0) * Rotation.from_rotvec(
                a * (Rotation.from_matrix(rot_0).inv() * Rotation.from_matrix(rot_c)).as_rotvec())
            rot, g = rot.as_matrix(), 0.0
        elif s < close_at + 6:
            tcp, rot, g = grasp, rot_c, closed * min(1.0, (s - close_at + 1) / 5)
        else:
            tcp, rot, g = grasp + np.array([0, 0, 0.01 * (s - close_at - 5)]), rot_c, closed
        t = np.eye(4)
        t[:3, :3] = rot
        t[:3, 3] = tcp - TCP_OFFSET * rot[:, 2]
        flange.append(t)
        grip.append(g)
        held.append(s >= close_at + 6 and not empty)
    g = np.asarray(grip)
    contact = int(np.nonzero(g >= 0.15)[0][0])
    return Trajectory(np.stack(flange), g, np.asarray(held), grasp, contact,
                      Rotation.from_euler("z", box_yaw, degrees=True).as_matrix())


def scene_boxes(traj: Trajectory, step: int, empty: bool = False) -> list[Box]:
    """The box (label 1) and the gripper (body, two fingers; label 2) at ``step``."""
    lift = traj.flange[step][:3, 3] - traj.flange[traj.contact_step + 5][:3, 3] if traj.held[step] else np.zeros(3)
    boxes = []
    if not empty:
        boxes.append(Box(np.array([traj.grasp_point[0], traj.grasp_point[1], BOX_HALF[2]]) + lift, traj.box_rot,
                         BOX_HALF, _texture(2, (200, 60, 50)), 0.003, 1))
    f = traj.flange[step]
    rot, o = f[:3, :3], f[:3, 3]
    grey = _texture(3, (90, 110, 140), 64)
    boxes.append(Box(o + 0.05 * rot[:, 2], rot, np.array([0.02, 0.045, 0.04]), grey, 0.004, 2))
    opening = MAX_OPENING * (1 - traj.gripper[step])
    for side in (-1, 1):
        centre = o + (TCP_OFFSET - 0.02) * rot[:, 2] + side * (opening / 2 + 0.006) * rot[:, 1]
        boxes.append(Box(centre, rot, np.array([0.011, 0.006, 0.035]), grey, 0.004, 2))
    return boxes


def write_mp4(path: Path, frames: list[np.ndarray], fps: int = 15) -> None:
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv444p"
        stream.options = {"crf": "8", "preset": "ultrafast"}
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


@dataclass
class EpisodeTruth:
    """What the converter must recover for the one grasp of an episode."""

    folder: Path
    contact_frame: int
    pre_contact_frame: int
    contact_uv: np.ndarray
    contact_xyz: np.ndarray
    rot_cam_from_gripper: np.ndarray
    mask_p: np.ndarray
    k: tuple[float, float, float, float]
    extra: dict = field(default_factory=dict)


def camera_poses(calibration: dict, serial: str, traj: Trajectory, wrist: bool) -> np.ndarray:
    """(N, 6) per-step camera poses in the base frame, as DROID logs them: an exterior camera's
    calibration as it is; the wrist camera's composed with the flange pose every step."""
    cal = np.asarray(calibration[f"{serial}_left"]["pose"], np.float64)
    if not wrist:
        return np.tile(cal, (len(traj.flange), 1))
    return np.stack([pose6((f @ matrix6(cal))[:3, 3], (f @ matrix6(cal))[:3, :3]) for f in traj.flange])


def ground_truth(traj: Trajectory, cams: np.ndarray, k, distance: float = 0.10) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(I_p step, contact_uv, contact_xyz, R_cam_from_gripper) by the definitions of docs/droid.md."""
    c = traj.contact_step
    tcp = traj.flange[:, :3, 3] + TCP_OFFSET * traj.flange[:, :3, 2]
    p = max(s for s in range(c) if np.linalg.norm(tcp[s] - tcp[c]) >= distance)
    cam = matrix6(cams[p])
    xyz = cam[:3, :3].T @ (tcp[c] - cam[:3, 3])
    fx, fy, cx, cy = k
    uv = np.array([fx * xyz[0] / xyz[2] + cx, fy * xyz[1] / xyz[2] + cy])
    return p, uv, xyz, cam[:3, :3].T @ traj.flange[c][:3, :3]


def write_raw_episode(folder: Path, calibration: dict, serial: str = "29838012", camera: str = "ext1",
                      size=(640, 360), stereo: bool = True, h5_intrinsics: bool = True, baseline: float = 0.12,
                      task: str = "Put the red block in the bowl", traj: Trajectory | None = None,
                      wrong_extrinsics: np.ndarray | None = None, empty: bool = False,
                      idle_steps: tuple[int, int] = (2, 2)) -> EpisodeTruth:
    """A raw DROID episode folder; returns the ground truth of its grasp.

    ``h5_intrinsics``: write the ZED's camera matrix at 1280x720 into the h5 (the converter must
    scale it to the video) or none (the converter falls back to the ZED 2 defaults).
    ``wrong_extrinsics``: a pose logged instead of the true one (a broken calibration)."""
    import h5py

    traj = traj or grasp_trajectory(empty=empty)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "recordings" / "MP4").mkdir(parents=True, exist_ok=True)
    wrist = camera == "wrist"
    true_cams = camera_poses(calibration, serial, traj, wrist)
    logged_cams = np.tile(wrong_extrinsics, (len(true_cams), 1)) if wrong_extrinsics is not None else true_cams
    k = zed2_k(*size)
    renderer = Renderer(k, size)
    left, pairs, labels, depths = [], [], [], []
    for s in range(len(traj.flange)):
        boxes = scene_boxes(traj, s, empty)
        t_cam = matrix6(true_cams[s])
        rgb, lab = renderer.render(t_cam, boxes)
        left.append(rgb)
        labels.append(lab)
        depths.append(renderer.last_depth_z)
        if stereo:
            t_right = t_cam.copy()
            t_right[:3, 3] += baseline * t_cam[:3, 0]
            pairs.append(np.hstack([rgb, renderer.render(t_right, boxes)[0]]))
    write_mp4(folder / "recordings" / "MP4" / f"{serial}.mp4", left)
    if stereo:
        write_mp4(folder / "recordings" / "MP4" / f"{serial}-stereo.mp4", pairs)
    n = len(traj.flange)
    moving = np.ones(n, bool)
    moving[:idle_steps[0]] = False
    moving[n - idle_steps[1]:] = False
    others = {"ext1": "ext1_cam_serial", "ext2": "ext2_cam_serial", "wrist": "wrist_cam_serial"}
    with h5py.File(folder / "trajectory.h5", "w") as h5:
        rs = h5.create_group("observation/robot_state")
        rs["cartesian_position"] = np.stack([pose6(f[:3, 3], f[:3, :3]) for f in traj.flange])
        rs["gripper_position"] = traj.gripper
        h5.create_group("observation/camera_extrinsics")[f"{serial}_left"] = logged_cams
        if h5_intrinsics:
            k720 = np.array([[530.0, 0, 639.5], [0, 530.0, 359.5], [0, 0, 1]])
            h5.create_group("observation/camera_intrinsics")[f"{serial}_left"] = np.tile(k720, (n, 1, 1))
        h5.create_group("observation/controller_info")["movement_enabled"] = moving
        h5.create_group("action")["joint_position"] = np.zeros((n, 7))
    meta = {"uuid": folder.name, "current_task": task, others[camera]: serial}
    (folder / f"metadata_{folder.name}.json").write_text(json.dumps(meta))
    if empty:
        return EpisodeTruth(folder, traj.contact_step, -1, np.zeros(2), np.zeros(3), np.eye(3), labels[0] == 1, k)
    p, uv, xyz, rot = ground_truth(traj, true_cams, k)
    return EpisodeTruth(folder, traj.contact_step, p, uv, xyz, rot, labels[p] == 1, k, {"depth_p": depths[p]})


def write_lerobot_droid(root: Path, calibration: dict, episodes: list[Trajectory], serial: str = "29838012",
                        size=(320, 180), fps: int = 15, tasks: tuple[str, ...] = ()) -> list[EpisodeTruth]:
    """A LeRobot v3.0 DROID dataset (the port's feature names): all episodes in one data file and
    one video file per camera (episodes back to back, as v3.0 packs them)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    key = "exterior_1_left"
    k = zed2_k(*size)
    renderer = Renderer(k, size)
    frames, rows, ep_rows, truths = [], [], [], []
    index = 0
    for e, traj in enumerate(episodes):
        cams = camera_poses(calibration, serial, traj, False)
        start = len(frames)
        labels = []
        for s in range(len(traj.flange)):
            rgb, lab = renderer.render(matrix6(cams[s]), scene_boxes(traj, s))
            frames.append(rgb)
            labels.append(lab)
            rows.append({
                "observation.state.cartesian_position": pose6(traj.flange[s][:3, 3], traj.flange[s][:3, :3]).astype(np.float32).tolist(),
                "observation.state.gripper_position": [float(traj.gripper[s])],
                f"camera_extrinsics.{key}": cams[s].astype(np.float32).tolist(),
                "language_instruction": tasks[e] if e < len(tasks) else "Pick up the red block",
                "timestamp": s / fps, "frame_index": s, "episode_index": e, "index": index, "task_index": 0})
            index += 1
        ep_rows.append({"episode_index": e, "tasks": [rows[-1]["language_instruction"]], "length": len(traj.flange),
                        "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": index - len(traj.flange),
                        "dataset_to_index": index, f"videos/observation.images.{key}/chunk_index": 0,
                        f"videos/observation.images.{key}/file_index": 0,
                        f"videos/observation.images.{key}/from_timestamp": start / fps,
                        f"videos/observation.images.{key}/to_timestamp": len(frames) / fps})
        # the truth from the exact float64 poses; the parquet holds float32, as the port casts
        p, uv, xyz, rot = ground_truth(traj, cams, k)
        truths.append(EpisodeTruth(root, start + traj.contact_step, start + p, uv, xyz, rot, labels[p] == 1, k,
                                   {"episode": e}))
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    (root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
    vdir = root / "videos" / f"observation.images.{key}" / "chunk-000"
    vdir.mkdir(parents=True, exist_ok=True)
    write_mp4(vdir / "file-000.mp4", frames, fps)
    pq.write_table(pa.Table.from_pylist(rows), root / "data" / "chunk-000" / "file-000.parquet")
    pq.write_table(pa.Table.from_pylist(ep_rows), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    w, h = size
    feats = {
        "observation.state.cartesian_position": {"dtype": "float32", "shape": [6], "names": {"axes": ["x", "y", "z", "roll", "pitch", "yaw"]}},
        "observation.state.gripper_position": {"dtype": "float32", "shape": [1], "names": {"axes": ["gripper"]}},
        f"observation.images.{key}": {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]},
        f"camera_extrinsics.{key}": {"dtype": "float32", "shape": [6], "names": {"axes": ["x", "y", "z", "roll", "pitch", "yaw"]}},
        "language_instruction": {"dtype": "string", "shape": [1], "names": None},
    }
    info = {"codebase_version": "v3.0", "robot_type": "Franka", "fps": fps, "total_episodes": len(episodes),
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "features": feats}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=1))
    return truths


def with_empty_regrasp(traj: Trajectory, open_steps: int = 4, close_steps: int = 10) -> Trajectory:
    """The grasp, then the gripper opens (dropping the box) and closes fully on nothing."""
    last = traj.flange[-1]
    n = open_steps + close_steps
    flange = np.concatenate([traj.flange, np.repeat(last[None], n, axis=0)])
    gripper = np.concatenate([traj.gripper, np.zeros(open_steps), np.ones(close_steps)])
    held = np.concatenate([traj.held, np.zeros(n, bool)])
    return Trajectory(flange, gripper, held, traj.grasp_point, traj.contact_step, traj.box_rot)
