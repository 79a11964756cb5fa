"""Scene sampling, grasp planning and the hand / object trajectories of one clip.

World frame: the support (table top) is z = 0, +z up; the person stands on the -y side and reaches
towards +y.  Everything is converted to the camera frame only for rendering.
"""
from __future__ import annotations

import os

import numpy as np

from . import hand as H
from . import objects as O
from .geometry import Prim, normalize, rot_axis_angle, slerp_rot, union_sdf
from .render import Buffers, Camera, raster

D_TIP = 0.004          # tip keypoint to object surface at contact (the pad is compressed)
HAND, ARM = 20, 21
TABLE, WALL, FLOOR, CLUTTER = 1, 2, 3, 5
UP = np.array([0, 0, 1.0])

KIND_WEIGHTS = {"box": 0.19, "block": 0.14, "can": 0.12, "bottle": 0.15, "mug": 0.2, "drawer": 0.2}


class RetryScene(Exception):
    pass


# ---------------------------------------------------------------------------- helpers
def smoothstep(x):
    x = np.clip(x, 0, 1)
    return x * x * (3 - 2 * x)


def minjerk(x):
    x = np.clip(x, 0, 1)
    return x ** 3 * (10 - 15 * x + 6 * x * x)


def bezier(P, s):
    P0, P1, P2, P3 = P
    u = 1 - s
    return u ** 3 * P0 + 3 * u * u * s * P1 + 3 * u * s * s * P2 + s ** 3 * P3


def look_at(pos, target, roll=0.0):
    f = normalize(target - pos)
    x = normalize(np.cross(f, UP))
    y = np.cross(f, x)
    R = np.stack([x, y, f], axis=1)        # world_from_cam
    if roll:
        R = R @ rot_axis_angle(np.array([0, 0, 1.0]), roll)
    return R


def arm_capsules(R_h, W, S, s):
    """Forearm from the wrist towards the elbow (bent at most 35 deg off the hand axis), then the
    upper arm towards the shoulder S."""
    back = -R_h[:, 0]
    toS = normalize(S - W)
    ang = np.arccos(np.clip(back @ toS, -1, 1))
    lim = np.deg2rad(35)
    if ang > lim:
        ax = normalize(np.cross(back, toS))
        u = rot_axis_angle(ax, lim) @ back
    else:
        u = toS
    W0 = W - R_h[:, 0] * 0.012 * s
    E = W0 + u * 0.26 * s
    Sp = S + normalize(S - E) * 0.05      # the upper arm ends at the shoulder (kept out of view)
    mid = W0 + (E - W0) * 0.35
    return [(W0, mid, 0.026 * s, "wrist"), (mid, E, 0.033 * s, "forearm"), (E, Sp, 0.045 * s, "upper")]


def sample_points(caps, n=5):
    """n points along each capsule axis: (points, radii, capsule index)."""
    A = np.array([c[0] for c in caps])
    B = np.array([c[1] for c in caps])
    r = np.array([c[2] for c in caps])
    s = np.linspace(0, 1, n)
    pts = A[:, None, :] + (B - A)[:, None, :] * s[None, :, None]
    k = len(caps)
    return pts.reshape(-1, 3), np.repeat(r, n), np.repeat(np.arange(k), n)


def move_prims(prims, R, t):
    return [p.transformed(R, t) for p in prims]


def _hash_noise(x, y, scale):
    """Cheap smooth-ish value noise from coordinates (deterministic)."""
    return (np.sin(x * scale * 12.9898 + y * scale * 78.233) * 43758.5453) % 1.0


# ---------------------------------------------------------------------------- textures
def table_texture(rng):
    kind = rng.choice(["wood", "plain", "checker", "speckle"])
    if kind == "wood":
        base = O.srgb_to_lin(np.array([0.55, 0.38, 0.22]) * rng.uniform(0.6, 1.25))
        f1, f2, ph = rng.uniform(25, 60), rng.uniform(2, 6), rng.uniform(0, 6)
        ang = rng.uniform(0, np.pi)
        ca, sa = np.cos(ang), np.sin(ang)

        def tex(P, n):
            u = P[:, 0] * ca + P[:, 1] * sa
            v = -P[:, 0] * sa + P[:, 1] * ca
            g = 0.5 + 0.5 * np.sin(f1 * v + 3.0 * np.sin(f2 * u + ph) + 1.5 * np.sin(3.1 * f2 * v))
            return base[None, :] * (0.82 + 0.3 * g[:, None])
        return tex, "wood"
    if kind == "checker":
        _, c1 = O.pick_colour(rng)
        c2 = O.srgb_to_lin(np.array([0.9, 0.9, 0.88]) * rng.uniform(0.8, 1.0))
        sq = rng.uniform(0.03, 0.07)

        def tex(P, n):
            k = (np.floor(P[:, 0] / sq) + np.floor(P[:, 1] / sq)) % 2
            return np.where(k[:, None] > 0, c1, c2)
        return tex, "checker"
    base = O.srgb_to_lin(np.array([rng.uniform(0.3, 0.9)] * 3) * rng.uniform(0.9, 1.1, 3))
    amp = 0.06 if kind == "plain" else 0.25

    def tex(P, n):
        g = _hash_noise(np.floor(P[:, 0] / 0.004), np.floor(P[:, 1] / 0.004), 1.0)
        return base[None, :] * (1 - amp / 2 + amp * g[:, None])
    return tex, kind


def wall_texture(rng):
    base = O.srgb_to_lin(np.array([rng.uniform(0.5, 0.95)] * 3) * rng.uniform(0.85, 1.1, 3))
    stripe = rng.random() < 0.3
    sf = rng.uniform(6, 14)

    def tex(P, n):
        out = np.broadcast_to(base, P.shape).copy()
        out *= (0.95 + 0.05 * np.sin(P[:, 0] * 3 + P[:, 1] * 2))[:, None]
        if stripe:
            out *= (0.9 + 0.1 * (np.sin(P[:, 0] * sf * 2 * np.pi) > 0))[:, None]
        return out
    return tex


def skin_colour(rng):
    light = np.array([0.95, 0.78, 0.66])
    dark = np.array([0.36, 0.22, 0.15])
    t = rng.uniform(0, 1)
    c = light * (1 - t) + dark * t
    c = c * rng.uniform(0.93, 1.05, 3)
    return O.srgb_to_lin(np.clip(c, 0, 1))


# ---------------------------------------------------------------------------- planner
class ClipPlan:
    """Everything needed to render one clip and write its labels."""


def plan_clip(rng, hard: bool, W: int, Hpx: int, kind=None, max_tries=16):
    """Sample a clip of the given object kind (drawn from KIND_WEIGHTS when None); a failed sample
    is redrawn with the same kind first, after 6 failures with a kind drawn from KIND_WEIGHTS."""
    last = None
    kinds = sorted(KIND_WEIGHTS)
    probs = np.array([KIND_WEIGHTS[k] for k in kinds])
    for attempt in range(max_tries):
        if kind is None or (attempt > 0 and attempt % 6 == 0):
            kind = kinds[rng.choice(len(kinds), p=probs / probs.sum())]
        try:
            return _plan_once(rng, hard, W, Hpx, kind)
        except RetryScene as e:     # resample the whole scene (deterministic: same rng stream)
            last = e
            if os.environ.get("CLEANROOM_DEBUG"):
                print("  retry:", kind, e, flush=True)
    raise RuntimeError(f"could not plan a clip: {last}")


def _plan_once(rng, hard, W, Hpx, kind):
    p = ClipPlan()
    p.hard = hard
    # ------------------------------------------------------------ timeline
    T = int(rng.integers(60, 121))
    hold = int(rng.integers(3, 6)) if hard else int(rng.integers(6, 13))
    s0_max = max(0, min(8, T - hold - 16 - 25))
    s0 = int(rng.integers(0, s0_max + 1))
    n_app_max = min(55, T - hold - 16 - s0)
    n_app = int(rng.integers(25, n_app_max + 1))
    c = s0 + n_app
    p.T, p.hold, p.s0, p.contact = T, hold, s0, c
    p.lift_frame = c + hold + 1               # first frame at which the object has moved

    # ------------------------------------------------------------ object and its placement
    cam_azim = np.deg2rad(rng.uniform(-40, 40))
    toward_cam = np.arctan2(-np.cos(cam_azim), -np.sin(cam_azim))   # azimuth of (-h) in xy
    yaw = rng.uniform(-np.pi, np.pi) if kind != "drawer" else np.deg2rad(rng.uniform(-25, 25))
    R_o = rot_axis_angle(UP, yaw)
    obj = _make_object(rng, kind, hard, toward_cam - yaw)
    t_o = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.0])
    p.obj, p.R_o, p.t_o = obj, R_o, t_o
    obj_world = move_prims(obj.prims, R_o, t_o)
    fixed_world = move_prims(obj.fixed_prims, R_o, t_o)

    # ------------------------------------------------------------ hand
    side = "right" if rng.random() < 0.6 else "left"
    finger = "index" if rng.random() < 0.75 else "middle"
    pair = "thumb-" + finger
    shape = H.HandShape(rng.uniform(0.88, 1.1), side)
    p.side, p.pair, p.finger, p.shape = side, pair, finger, shape
    lat = np.array([1.0, 0, 0]) if side == "right" else np.array([-1.0, 0, 0])
    S = t_o + np.array([0, -rng.uniform(0.38, 0.55), rng.uniform(0.3, 0.45)]) + lat * rng.uniform(0.12, 0.25)
    p.shoulder = S

    # ------------------------------------------------------------ grasp choice
    best = None
    cands = list(obj.candidates)
    order = rng.permutation(len(cands))
    ks = {f: float(np.clip(rng.normal(0.6, 0.2), 0.2, 0.95)) for f in H.FINGERS}
    others_opts = [ks, {f: min(0.98, v + 0.3) for f, v in ks.items()}, {f: 0.15 for f in ks}]
    for oi, ksel in enumerate(others_opts):
        others = {f: H.curl_pose(ksel[f], spread=rng.normal(0, 3)) for f in H.FINGERS}
        for ci in order:
            pA, pB, nA, nB, dirs = cands[ci]
            pAw, pBw = R_o @ pA + t_o, R_o @ pB + t_o
            nAw, nBw = R_o @ nA, R_o @ nB
            for z in dirs:
                zw = R_o @ z
                cl, pose, R_h, Wg, err = grasp_hand_pose(shape, finger, others, pAw, pBw, nAw, nBw, zw)
                if err > 1e-4:
                    continue
                cost, info = score_grasp(shape, pose, R_h, Wg, finger, obj_world, fixed_world, S)
                cost += rng.uniform(0, 8)        # variety among near-equal options
                if best is None or cost < best[0]:
                    best = (cost, dict(pA=pAw, pB=pBw, nA=nAw, nB=nBw, z=zw, closure=cl, pose=pose,
                                       R_h=R_h, W=Wg, others=others, curls=ksel, info=info))
        if best is not None and best[0] < 50:
            break
    if best is None or best[0] >= 50:
        raise RetryScene(f"no feasible grasp for {kind}")
    g = best[1]
    p.grasp = g

    # ------------------------------------------------------------ trajectories
    _trajectories(p, rng, hard)
    _check_collisions(p, obj_world, fixed_world)

    p.skin = skin_colour(rng)
    p.sleeve = O.pick_colour(rng)[1] if rng.random() < 0.6 else p.skin

    # ------------------------------------------------------------ camera and static scene
    target = 0.5 * (g["pA"] + g["pB"])
    obj_ctr = np.mean([pr.bsphere()[0] for pr in obj_world], axis=0)
    err = None
    for cam_try in range(8):
        aim_mix = rng.uniform(0.3, 0.8)
        az = cam_azim if cam_try == 0 else float(np.clip(cam_azim + np.deg2rad(rng.uniform(-30, 30)),
                                                         np.deg2rad(-45), np.deg2rad(45)))
        cam, R_wc, cam_pos, cam_info = sample_camera(rng, W, Hpx, target * aim_mix + obj_ctr * (1 - aim_mix), az)
        p.cam, p.R_wc, p.cam_pos, p.cam_info = cam, R_wc, cam_pos, cam_info
        p.R_cw = R_wc.T
        p.t_cw = -R_wc.T @ cam_pos
        if cam_pos[2] < 0.08:
            err = RetryScene("camera too low")
            continue
        arm_pts = np.concatenate([sample_points(p.arm_world[t], 8)[0] for t in range(0, p.T, 3)])
        if np.min(np.linalg.norm(arm_pts - cam_pos, axis=1)) < 0.15:
            err = RetryScene("arm too close to the camera")
            continue
        ends = np.array([p.arm_world[t][2][1] for t in range(p.T)]) @ p.R_cw.T + p.t_cw
        zc = np.maximum(ends[:, 2], 0.02)
        uv_end = cam.project(np.concatenate([ends[:, :2], zc[:, None]], axis=1))
        mpx = cam.fx * 0.06 / zc + 4           # the rounded end (r <= 5 cm) must stay outside
        if np.any((ends[:, 2] > -0.06) & (uv_end[:, 0] > -mpx) & (uv_end[:, 0] < W + mpx) &
                  (uv_end[:, 1] > -mpx) & (uv_end[:, 1] < Hpx + mpx)):
            err = RetryScene("the end of the arm would be in view")
            continue
        _build_static(p, rng, kind, fixed_world, obj_world)
        try:
            _check_views(p)
            err = None
            break
        except RetryScene as e:
            err = e
    if err is not None:
        raise err
    _look(p, rng, hard)
    _words(p, rng)
    return p


def _make_object(rng, kind, hard, toward_cam_local):
    if kind == "box":
        return O.make_box(rng, small=False, hard=hard)
    if kind == "block":
        return O.make_box(rng, small=True, hard=hard)
    if kind == "can":
        return O.make_can(rng)
    if kind == "bottle":
        return O.make_bottle(rng)
    if kind == "mug":
        return O.make_mug(rng, toward_cam_local)
    return O.make_drawer(rng)


def sample_camera(rng, W, Hpx, aim, azim):
    hfov = np.deg2rad(rng.uniform(50, 80))
    fx = W / 2 / np.tan(hfov / 2)
    fy = fx * rng.uniform(0.995, 1.005)
    cx = W / 2 - 0.5 + rng.uniform(-0.02, 0.02) * W
    cy = Hpx / 2 - 0.5 + rng.uniform(-0.02, 0.02) * Hpx
    cam = Camera(W, Hpx, round(fx, 3), round(fy, 3), round(cx, 3), round(cy, 3))
    pitch = np.deg2rad(rng.uniform(20, 70))
    dist = rng.uniform(0.35, 0.9)
    h = np.array([np.sin(azim), np.cos(azim), 0.0])
    look = np.cos(pitch) * h - np.sin(pitch) * UP
    aim = aim + rng.normal(0, 0.015, 3)
    pos = aim - dist * look
    R = look_at(pos, aim, roll=np.deg2rad(rng.uniform(-4, 4)))
    R = R @ rot_axis_angle(np.array([0, 1.0, 0]), np.deg2rad(rng.uniform(-6, 6)))
    return cam, R, pos, dict(hfov_deg=float(np.rad2deg(hfov)), pitch_deg=float(np.rad2deg(pitch)),
                             dist_m=float(dist), azim_deg=float(np.rad2deg(azim)),
                             height_m=float(pos[2]))


def grasp_hand_pose(shape, finger, others, pA, pB, nA, nB, z):
    """Pose the hand so that the pair's tip keypoints sit D_TIP off the two contact points and the
    gripper z (palm normal made orthogonal to the closing line) equals the approach direction."""
    tipA = pA + nA * D_TIP
    tipB = pB + nB * D_TIP
    width = np.linalg.norm(tipB - tipA)
    cl = H.closure_for_aperture(shape, finger, others, width)
    pose = H.pinch_pose(finger, cl, others)
    J = H.local_joints(shape, pose)
    Rl, ol = H.gripper_frame(J, shape.side, "thumb-" + finger)
    y = normalize(tipB - tipA)
    zz = normalize(z - (z @ y) * y)
    x = np.cross(y, zz)
    Rw = np.stack([x, y, zz], axis=1)
    R_h = Rw @ Rl.T
    Wg = 0.5 * (tipA + tipB) - R_h @ ol
    err = abs(np.linalg.norm(J[H.TIP[finger]] - J[4]) - width)
    return cl, pose, R_h, Wg, err


def _overlaps(shape, J, R_h, Wr, finger, obj_world, fixed_world, S, allow_tips=True):
    caps = H.capsules(shape, J)
    arm = arm_capsules(R_h, Wr, S, shape.s)
    pts, rad, which = sample_points(caps, 5)
    apts, arad, _ = sample_points(arm, 14)
    pts = np.concatenate([pts, apts])
    rad = np.concatenate([rad, arad])
    which = np.concatenate([which, np.full(len(apts), -1)])
    pen = rad - union_sdf(obj_world, pts)
    if allow_tips:
        for ci in (H.CAPSULE_DISTAL["thumb"], H.CAPSULE_DISTAL[finger]):
            sel = which == ci
            pen[sel] -= (caps[ci][2] - D_TIP) + 0.0015
    worst_obj = float(pen.max())
    worst_fix = float((rad - union_sdf(fixed_world, pts)).max()) if fixed_world else -1.0
    worst_tab = float((rad - pts[:, 2]).max())
    return worst_obj, worst_fix, worst_tab, pts, rad


def score_grasp(shape, pose, R_h, Wg, finger, obj_world, fixed_world, S):
    J = Wg + H.local_joints(shape, pose) @ R_h.T
    wo, wf, wt, pts, rad = _overlaps(shape, J, R_h, Wg, finger, obj_world, fixed_world, S)
    cost = 0.0
    for w in (wo, wf, wt):
        if w > 0.003:
            cost += 50 + 2000 * w
    back = -R_h[:, 0]
    ang = float(np.rad2deg(np.arccos(np.clip(back @ normalize(S - Wg), -1, 1))))
    if ang > 80:
        cost += 50 + ang
    cost += 0.3 * ang
    n = H.palm_normal(J, shape.side)
    palm_c = J[[0, 5, 9, 13, 17]].mean(axis=0)
    gc = 0.5 * (J[4] + J[H.TIP[finger]])
    if n @ normalize(gc - palm_c) < 0.2:
        cost += 100
    return cost, dict(pen_obj=wo, pen_fix=wf, pen_table=wt, wrist_bend_deg=ang)


def _trajectories(p, rng, hard):
    g = p.grasp
    T, c, s0, hold = p.T, p.contact, p.s0, p.hold
    shape, finger = p.shape, p.finger
    R_g, W_g = g["R_h"], g["W"]
    zapp = g["z"]
    # ---------------- approach path (curved, ends along the approach direction)
    toS = normalize(p.shoulder - W_g)
    lateral = normalize(np.cross(toS, UP)) * rng.choice([-1, 1])
    back = rng.uniform(0.22, 0.34)
    W_s = W_g + toS * back + UP * rng.uniform(0.02, 0.1) + lateral * rng.uniform(0.0, 0.1)
    W_s[2] = max(W_s[2], 0.06)
    pre = W_g - zapp * rng.uniform(0.04, 0.07)
    P1 = W_s + (pre - W_s) * 0.35 + lateral * rng.uniform(0.04, 0.1) + UP * rng.uniform(0.0, 0.06)
    ctrl = (W_s, P1, pre, W_g)
    ax = normalize(rng.normal(size=3))
    R_s = rot_axis_angle(ax, np.deg2rad(rng.uniform(20, 45))) @ R_g
    c_w = c - int(rng.integers(1, 4))       # the wrist settles 1-3 frames before the fingers close
    width = np.linalg.norm((g["pB"] + g["nB"] * D_TIP) - (g["pA"] + g["nA"] * D_TIP))
    c_open = H.closure_for_aperture(shape, finger, g["others"], width + rng.uniform(0.03, 0.05))
    c_open = min(c_open, max(g["closure"] - 0.15, 0.0))
    c0 = rng.uniform(0.3, 0.6)
    n_close = int(rng.integers(6, 12))
    k_start = {f: rng.uniform(0.1, 0.4) for f in H.FINGERS}
    spreads = {f: g["others"][f][0] for f in H.FINGERS}
    # ---------------- lift / slide / pull
    action = p.obj.action_kinds[rng.integers(len(p.obj.action_kinds))]
    p.motion = action
    if action == "lift":
        mdir = normalize(UP + np.array([rng.normal(0, 0.15), -abs(rng.normal(0.2, 0.15)), 0]))
        rot_ax = normalize(np.cross(UP, normalize(rng.normal(size=3))))
        rot_max = np.deg2rad(rng.uniform(0, 8))
        travel = 0.25
    elif action == "slide":
        a = rng.uniform(0, 2 * np.pi)
        mdir = np.array([np.cos(a), np.sin(a), 0.0])
        rot_ax, rot_max = UP, np.deg2rad(rng.uniform(-10, 10))
        travel = 0.2
    else:
        mdir = p.R_o @ p.obj.pull_axis
        rot_ax, rot_max = UP, 0.0
        travel = p.obj.max_travel
    if hard:
        v0, acc = rng.uniform(0.002, 0.005), rng.uniform(0.0002, 0.0008)
    else:
        v0, acc = rng.uniform(0.006, 0.012), rng.uniform(0.0005, 0.0015)
    p.motion_dir = mdir
    p.lift_v0, p.lift_acc = v0, acc
    gc = 0.5 * (g["pA"] + g["pB"])
    # ---------------- jitter of the fingers that are not in the pair
    free = [f for f in H.FINGERS if f != finger]
    jit_mm = rng.uniform(1.0, 4.0) if hard else rng.uniform(0.1, 0.5)
    sigma = np.deg2rad(1.0)
    offs = {f: np.zeros(4) for f in free}
    noise_seq = rng.standard_normal((T, len(free), 4))

    # calibrate sigma: mean tip motion per frame at the grasp pose
    def pose_with(offsets, base_pose):
        q = {k: np.array(v, float) for k, v in base_pose.items()}
        for f in free:
            q[f] = q[f] + np.rad2deg(offsets[f])
        return q
    base = g["pose"]
    tips0 = H.local_joints(shape, base)[[H.TIP[f] for f in free]]
    trial = []
    o = {f: np.zeros(4) for f in free}
    prev = tips0
    for i in range(30):
        for j, f in enumerate(free):
            o[f] = 0.5 * o[f] + sigma * noise_seq[i, j] * np.array([0.3, 1, 1, 1])
        tips = H.local_joints(shape, pose_with(o, base))[[H.TIP[f] for f in free]]
        trial.append(np.linalg.norm(tips - prev, axis=1).mean())
        prev = tips
    sigma *= (jit_mm / 1000.0) / max(np.mean(trial[1:]), 1e-6)
    p.jitter_mm = jit_mm

    R_list, W_list, poses, Ro_list, to_list = [], [], [], [], []
    for t in range(T):
        # -------- wrist
        if t <= s0:
            R_h, Wt = R_s, W_s
        elif t < c_w:
            s = minjerk((t - s0) / (c_w - s0))
            Wt = bezier(ctrl, s)
            R_h = slerp_rot(R_s, R_g, minjerk(min(1.0, (t - s0) / (0.85 * (c_w - s0)))))
        else:
            R_h, Wt = R_g, W_g
        # -------- fingers
        if t >= c:
            cl = g["closure"]
        elif t >= c - n_close:
            # closing with non-zero speed until the tips meet the surface at frame c
            x = (t - (c - n_close)) / n_close
            cl = c_open + (g["closure"] - c_open) * (smoothstep(x * 0.8) / smoothstep(0.8))
        else:
            x = (t - s0) / max(1, (c - n_close - s0))
            cl = c0 + (c_open - c0) * smoothstep(x * 1.6)
        pose = H.pinch_pose(finger, cl, g["others"])
        kk = smoothstep((t - s0) / max(1, c - s0))
        for f in free:
            k = k_start[f] + (g["curls"][f] - k_start[f]) * kk
            pose[f] = H.curl_pose(k, spread=spreads[f])
        for j, f in enumerate(free):
            offs[f] = 0.5 * offs[f] + sigma * noise_seq[t, j] * np.array([0.3, 1, 1, 1])
            pose[f] = pose[f] + np.rad2deg(offs[f])
        # -------- rigid motion after the hold
        Ro, to = p.R_o, p.t_o
        if t >= p.lift_frame:
            k = t - (c + hold)
            dist = min(v0 * k + 0.5 * acc * k * k, travel)
            ang = rot_max * smoothstep(dist / 0.1)
            Rk = rot_axis_angle(rot_ax, ang)
            dk = mdir * dist
            R_h = Rk @ R_h
            Wt = Rk @ (Wt - gc) + gc + dk
            Ro = Rk @ p.R_o
            to = Rk @ (p.t_o - gc) + gc + dk
        R_list.append(R_h)
        W_list.append(np.array(Wt))
        poses.append(pose)
        Ro_list.append(Ro)
        to_list.append(to)
    p.R_h, p.W_h, p.poses, p.R_obj, p.t_obj = R_list, W_list, poses, Ro_list, to_list
    p.joints_world = [W_list[t] + H.local_joints(shape, poses[t]) @ R_list[t].T for t in range(T)]
    p.arm_world = [arm_capsules(R_list[t], W_list[t], p.shoulder, shape.s) for t in range(T)]
    # contact geometry at the contact frame (object still at rest)
    p.contact_points = (g["pA"], g["pB"])
    p.contact_mid = 0.5 * (g["pA"] + g["pB"])


def _check_collisions(p, obj_world, fixed_world):
    worst = -1.0
    for t in range(0, p.contact + 1):
        J = p.joints_world[t]
        wo, wf, wt, _, _ = _overlaps(p.shape, J, p.R_h[t], p.W_h[t], p.finger, obj_world, fixed_world,
                                     p.shoulder)
        worst = max(worst, wo, wf, wt)
        if max(wo, wf, wt) > 0.006:
            raise RetryScene(f"hand passes through the scene at frame {t} ({max(wo, wf, wt) * 1000:.1f} mm)")
    p.max_overlap_approach_mm = worst * 1000


def _build_static(p, rng, kind, fixed_world, obj_world):
    y_back = max(0.25, max(float(np.max([pr.bsphere()[0][1] + pr.bsphere()[1] for pr in fixed_world]))
                           if fixed_world else 0.0, 0.0) + 0.02)
    y_wall = p.t_o[1] + max(rng.uniform(0.25, 0.9), y_back)
    y_near = min(p.cam_pos[1] - rng.uniform(-0.3, 0.3), p.t_o[1] - 0.3)
    xc = p.t_o[0] + rng.uniform(-0.2, 0.2)
    halfx = rng.uniform(0.55, 1.0)
    ttex, tkind = table_texture(rng)
    thick = 0.03
    table = Prim("box", TABLE, (0.5, 0.5, 0.5), spec=rng.uniform(0, 0.15), shin=15, tex=ttex,
                 c=(xc, 0.5 * (y_near + y_wall), -thick / 2), R=np.eye(3),
                 h=(halfx, 0.5 * (y_wall - y_near), thick / 2))
    wall = Prim("plane", WALL, (0.7, 0.7, 0.7), tex=wall_texture(rng), p=(0, y_wall, 0),
                R=np.stack([[1, 0, 0], [0, 0, 1], [0, -1, 0]], axis=1).astype(float), lim=(np.inf, np.inf))
    fl = O.srgb_to_lin(np.array([rng.uniform(0.15, 0.5)] * 3))
    floor = Prim("plane", FLOOR, fl, p=(0, 0, -0.74), R=np.eye(3), lim=(np.inf, np.inf))
    statics = [table, wall, floor] + list(fixed_world)
    # clutter: a couple of unrelated things on the table, away from the grasp and the path
    clutter = []
    if kind != "drawer":
        path = np.array(p.W_h[: p.contact + 1])
        cam_xy = p.cam_pos[:2]
        for _ in range(int(rng.integers(0, 3))):
            for _try in range(6):
                ang = rng.uniform(0, 2 * np.pi)
                r = rng.uniform(0.14, 0.32)
                cpos = p.t_o + np.array([np.cos(ang) * r, np.sin(ang) * r, 0])
                size = rng.uniform(0.03, 0.09, 3)
                if cpos[1] > y_wall - 0.06:
                    continue
                rad = np.linalg.norm(size)
                if np.min(np.linalg.norm(path[:, :2] - cpos[:2], axis=1)) < rad + 0.12:
                    continue
                # not between the camera and the object
                d = p.t_o[:2] - cam_xy
                s = np.clip((cpos[:2] - cam_xy) @ d / (d @ d), 0, 1)
                if np.linalg.norm(cam_xy + s * d - cpos[:2]) < rad + 0.06 and s > 0.1:
                    continue
                _, col = O.pick_colour(rng)
                if rng.random() < 0.5:
                    pr = Prim("box", CLUTTER, col, spec=0.05, c=cpos + np.array([0, 0, size[2]]),
                              R=rot_axis_angle(UP, rng.uniform(0, np.pi)), h=size * np.array([0.6, 0.6, 1]))
                else:
                    pr = Prim("frustum", CLUTTER, col, spec=0.3, c=cpos, R=np.eye(3), r0=size[0] * 0.5,
                              r1=size[0] * 0.5, H=size[2] * 2)
                clutter.append(pr)
                break
    p.statics = statics + clutter
    p.table_kind = tkind
    p.ground_planes_world = [(np.array([0, 0, 0.0]), UP), (np.array([0, y_wall, 0]), np.array([0, -1.0, 0]))]


def _look(p, rng, hard):
    el = np.deg2rad(rng.uniform(25, 80))
    az = rng.uniform(0, 2 * np.pi)
    Lw = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    tint = np.array([1.0, 0.96, 0.9]) if rng.random() < 0.5 else np.array([0.92, 0.96, 1.03])
    tint = tint * rng.uniform(0.97, 1.03, 3)
    p.light = dict(dir=p.R_cw @ Lw, up=p.R_cw @ UP, ambient=rng.uniform(0.15 if hard else 0.25, 0.5),
                   intensity=rng.uniform(0.85, 1.2), color=tint, soft=int(rng.integers(1, 4)),
                   bg=np.array([0.6, 0.65, 0.7]))
    p.light_world_dir = Lw
    p.exposure = rng.uniform(0.9, 1.15)
    p.rgb_noise = rng.uniform(2.0, 5.0) if hard else rng.uniform(0.8, 2.0)
    p.flicker = 0.03 if hard else 0.005
    p.vignette = rng.uniform(0.0, 0.25)
    p.blur = rng.uniform(0.5, 0.8)
    if hard:
        p.depth_prm = dict(k_noise=rng.uniform(2e-3, 5e-3), p_drop=rng.uniform(0.01, 0.03),
                           n_blobs=rng.uniform(2, 8), fly_frac=rng.uniform(0.2, 0.5),
                           min_range=rng.uniform(0.14, 0.2), max_range=rng.uniform(2.5, 4.0),
                           shadow_px=int(rng.integers(3, 9)))
        p.joint_noise = rng.uniform(0.001, 0.003)
    else:
        p.depth_prm = dict(k_noise=rng.uniform(1e-3, 2.5e-3), p_drop=rng.uniform(0.002, 0.01),
                           n_blobs=rng.uniform(0, 3), fly_frac=rng.uniform(0.05, 0.2),
                           min_range=rng.uniform(0.1, 0.15), max_range=rng.uniform(3.0, 4.5),
                           shadow_px=int(rng.integers(0, 5)))
        p.joint_noise = rng.uniform(0.0002, 0.0008)


# ---------------------------------------------------------------------------- per-frame geometry
def hand_prims_world(p, t):
    J = p.joints_world[t]
    prims = []
    skin = p.skin
    for a, b, r, part in H.capsules(p.shape, J):
        col = skin * (0.97 if part == "palm" else 1.0)
        prims.append(Prim("capsule", HAND, col, spec=0.08, shin=12, a=a, b=b, r=r))
    for a, b, r, part in p.arm_world[t]:
        col = skin if part == "wrist" else p.sleeve
        pr = Prim("capsule", ARM, col, spec=0.05, shin=10, a=a, b=b, r=r)
        pr.no_shadow = part == "upper"      # the upper arm's shadow is left out (cost)
        prims.append(pr)
    return prims


def object_prims_world(p, t):
    return move_prims(p.obj.prims, p.R_obj[t], p.t_obj[t])


def to_cam(p, prims):
    return [pr.transformed(p.R_cw, p.t_cw) for pr in prims]


def _check_views(p):
    """Low-resolution look at frames 0 and contact: the object unoccluded at 0, the grasp seen."""
    sc = 4
    cam = Camera(p.cam.W // sc, p.cam.H // sc, p.cam.fx / sc, p.cam.fy / sc,
                 (p.cam.cx + 0.5) / sc - 0.5, (p.cam.cy + 0.5) / sc - 0.5)
    statics = to_cam(p, p.statics)

    def labels(t, with_hand=True):
        buf = Buffers(cam.H, cam.W)
        prims = statics + to_cam(p, object_prims_world(p, t))
        if with_hand:
            prims = prims + to_cam(p, hand_prims_world(p, t))
        raster(prims, cam, buf)
        return buf

    b0 = labels(0, False)
    n_obj = int((b0.lab == O.OBJ).sum())
    if n_obj < 6:
        raise RetryScene("object too small or hidden at frame 0")
    # the object should not be cut by the image border much
    m = b0.lab == O.OBJ
    if m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any():
        raise RetryScene("object touches the image border at frame 0")
    b0h = labels(0, True)
    if int((b0h.lab == O.OBJ).sum()) < n_obj:
        raise RetryScene("hand occludes the object at frame 0")
    bc = labels(p.contact, True)
    if int((bc.lab == O.OBJ).sum()) < 0.25 * n_obj:
        raise RetryScene("object hidden at contact")
    # contact point inside the image, and at least one of the pair's tips visible
    uv = cam.project((p.R_cw @ p.contact_mid + p.t_cw)[None])[0]
    if not (2 <= uv[0] < cam.W - 2 and 2 <= uv[1] < cam.H - 2):
        raise RetryScene("contact outside the image")
    J = p.joints_world[p.contact] @ p.R_cw.T + p.t_cw
    seen = 0
    for j in (4, H.TIP[p.finger]):
        u, v = np.round(cam.project(J[j][None])[0]).astype(int)
        if 0 <= u < cam.W and 0 <= v < cam.H and bc.lab[v, u] == HAND and abs(bc.z[v, u] - J[j, 2]) < 0.02:
            seen += 1
    if seen == 0:
        raise RetryScene("neither fingertip of the pair visible at contact")
    # the hand should be in view at contact
    p.tips_visible_contact = seen


def _words(p, rng):
    obj = p.obj
    col = obj.colour_name
    noun = obj.name
    if p.motion == "lift":
        verb = ["pick up", "lift", "pick up"][rng.integers(3)]
        p.action = "pick up"
        p.instruction = f"{verb} the {col} {noun}"
    elif p.motion == "slide":
        d = p.R_cw @ p.motion_dir
        if abs(d[0]) > abs(d[2]):
            where = "to the right" if d[0] > 0 else "to the left"
        else:
            where = "away" if d[2] > 0 else "closer"
        p.action = "slide"
        p.instruction = f"slide the {col} {noun} {where}"
    else:
        p.action = "open"
        p.instruction = ["open the drawer", "pull the drawer open", f"open the {col} drawer"][rng.integers(3)]
    p.object_word = noun
