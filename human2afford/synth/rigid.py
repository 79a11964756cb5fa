"""Rotations, quaternions, projection and the conventions' gripper frame for the generator.

Kept independent of the pipeline's own geometry module on purpose: the ground truth is an
independent implementation of docs/format.md, so a shared bug cannot hide itself.
World frame: table plane z = 0, +z up, metres. Camera frame: OpenCV (+x right, +y down, +z fwd).
"""
from __future__ import annotations

import numpy as np

UP = np.array([0.0, 0.0, 1.0])


def unit(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> same shape, unit length along the last axis."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: unit-free axis (3,), angle radians -> (3, 3) rotation."""
    k = unit(np.asarray(axis, float))
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def rotvec(v: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) radians -> (3, 3) rotation."""
    a = float(np.linalg.norm(v))
    return np.eye(3) if a < 1e-12 else axis_angle(v, a)


def random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A rotation about a random axis by an angle uniform in [0, max_angle] radians."""
    return axis_angle(rng.normal(size=3), rng.uniform(0, max_angle))


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) unit quaternion (w, x, y, z) with w >= 0."""
    m = R
    tr = np.trace(m)
    if tr > 0:
        s = 2 * np.sqrt(1 + tr)
        q = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
        q = np.zeros(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = s / 4
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.asarray(q, float)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """(4,) quaternion (w, x, y, z) -> (3, 3) rotation."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def slerp(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    """Geodesic interpolation between two rotations, s in [0, 1]."""
    d = R0.T @ R1
    angle = np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1))
    if angle < 1e-9:
        return R0.copy()
    w = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]])
    if np.linalg.norm(w) < 1e-9:  # angle ~ pi: axis from the symmetric part
        w = np.sqrt(np.maximum(np.diag(d) + 1, 0))
    return R0 @ axis_angle(w, s * angle)


def gripper_frame(tip_a: np.ndarray, tip_b: np.ndarray, palm_n: np.ndarray) -> np.ndarray:
    """Conventions' R = F(v_fp, n_palm): columns x, y, z of the gripper. Inputs (3,) any frame."""
    y = unit(tip_b - tip_a)
    z = unit(palm_n - np.dot(palm_n, y) * y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def palm_normal(joints: np.ndarray, side: str) -> np.ndarray:
    """Conventions' formula on (21, 3) joints: right cross(j5-j0, j17-j0), left its negation."""
    n = unit(np.cross(joints[5] - joints[0], joints[17] - joints[0]))
    return n if side == "right" else -n


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """(3, 3) R_world_from_cam (columns: camera x right, y down, z forward in world coords)."""
    z = unit(target - eye)
    x = unit(np.cross(-UP, z))
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return R @ axis_angle(np.array([0.0, 0.0, 1.0]), roll)


def project(points_cam: np.ndarray, K: tuple[float, float, float, float]) -> np.ndarray:
    """(N, 3) camera-frame metres -> (N, 2) pixels (u, v); K = (fx, fy, cx, cy)."""
    fx, fy, cx, cy = K
    z = points_cam[:, 2]
    return np.stack([fx * points_cam[:, 0] / z + cx, fy * points_cam[:, 1] / z + cy], axis=1)
