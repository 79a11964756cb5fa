"""Clean-room synthetic grasp clips: mp4 + sidecar + sensor depth + ground truth.

    python -m tests.cleanroom.generate --out DIR --clips N --seed S [--set easy|hard] [--size 640x480]

Each clip NAME gets NAME.mp4, NAME.json (sidecar), NAME.depth.npz, NAME.gt.json, NAME.mask0.png and
NAME.masks.npz.  Clip i of (seed, set) depends only on (seed, set, i), so --clips 1 reproduces the
first clip of a larger run byte for byte.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import zipfile

import av
import cv2
import numpy as np

from . import hand as H
from . import objects as O
from .geometry import quat_wxyz_from_rot
from .render import SH_STRIDE, Buffers, DepthSensor, Shader, raster, shadow_map_mask, shadow_mask, to_srgb8, upsample_lit, vignette_map
from .scene import HAND, KIND_WEIGHTS, TABLE, hand_prims_world, object_prims_world, plan_clip, to_cam

FPS = 30
SET_ID = {"easy": 1, "hard": 2}


# ---------------------------------------------------------------------------- writers
def save_npz(path, level=1, **arrays):
    """np.savez_compressed without time stamps: the same arrays give the same bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for key, arr in arrays.items():
            zi = zipfile.ZipInfo(key + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            zi.compress_type = zipfile.ZIP_DEFLATED
            for attr in ("_compresslevel", "compress_level"):   # python <= 3.12 / >= 3.13
                try:
                    setattr(zi, attr, level)
                except AttributeError:
                    pass
            zi.external_attr = 0o644 << 16
            with zf.open(zi, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(arr), allow_pickle=False)


class VideoWriter:
    def __init__(self, path, W, H, crf=18):
        self.c = av.open(path, "w", format="mp4")
        s = self.c.add_stream("libx264", rate=FPS)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.codec_context.thread_count = 1
        s.options = {"crf": str(crf), "preset": "ultrafast", "x264-params": "asm=0:threads=1:sliced-threads=0"}
        self.s = s

    def write(self, rgb):
        fr = av.VideoFrame.from_ndarray(rgb, format="rgb24")
        for pkt in self.s.encode(fr):
            self.c.mux(pkt)

    def close(self):
        for pkt in self.s.encode():
            self.c.mux(pkt)
        self.c.close()


def _r(x, nd=6):
    return [round(float(v), nd) for v in np.ravel(x)]


def _rows(a, nd=6):
    return [[round(float(v), nd) for v in row] for row in np.asarray(a)]


# ---------------------------------------------------------------------------- one clip
def render_clip(p, rng, out_dir, name):
    cam = p.cam
    Wd, Hd = cam.W, cam.H
    L = p.light["dir"]
    planes = [(p.R_cw @ q + p.t_cw, p.R_cw @ n) for q, n in p.ground_planes_world]
    statics = to_cam(p, p.statics)
    base = Buffers(Hd, Wd)
    raster(statics, cam, base)
    obj0 = to_cam(p, object_prims_world(p, 0))
    rest = base.copy()
    raster(obj0, cam, rest)
    static_casters = [pr for pr in statics if pr.kind != "plane" and pr.label != TABLE]
    lit_rest = shadow_mask(static_casters + obj0, cam, rest, L, planes)
    lit_base = shadow_mask(static_casters, cam, base, L, planes)
    shader = Shader(cam, p.light)
    soft = p.light["soft"]
    rad_rest = shader.shade(rest, upsample_lit(lit_rest, Wd, Hd, soft))
    rad_base = shader.shade(base, upsample_lit(lit_base, Wd, Hd, soft))
    sensor = DepthSensor(cam, rng, p.depth_prm)
    pad = 3 * SH_STRIDE + 2 * soft + 2
    vig = vignette_map(Wd, Hd, p.vignette) if p.vignette > 0 else None

    vw = VideoWriter(os.path.join(out_dir, name + ".mp4"), Wd, Hd)
    depth = np.zeros((p.T, Hd, Wd), np.uint16)
    masks = np.zeros((p.T, Hd, Wd), np.uint8)
    bank = [np.rint(rng.standard_normal((Hd, Wd, 3)) * p.rgb_noise).astype(np.int16) for _ in range(3)]
    hand_seen = []
    z0_clean = None
    for t in range(p.T):
        moved = t >= p.lift_frame
        ref = base if moved else rest
        buf = ref.copy()
        objc = to_cam(p, object_prims_world(p, t))
        if moved:
            raster(objc, cam, buf)
        handc = to_cam(p, hand_prims_world(p, t))
        raster(handc, cam, buf)
        casters = [pr for pr in handc if not getattr(pr, "no_shadow", False)]
        changed = buf.z != ref.z
        if moved:
            lit = lit_base.copy()
            fix = shadow_mask(static_casters, cam, buf, L, planes, only=changed) if static_casters else None
            dyn = shadow_map_mask(casters + objc, cam, buf, L)
        else:
            lit = lit_rest.copy()
            fix = shadow_mask(static_casters + obj0, cam, buf, L, planes, only=changed)
            dyn = shadow_map_mask(casters, cam, buf, L)
        ch = changed[::SH_STRIDE, ::SH_STRIDE]
        lit[ch] = fix[ch] if fix is not None else 1.0
        lit *= dyn
        # only the window where the frame differs from the cached still image is shaded again
        rad = (rad_base if moved else rad_rest).copy()
        rows = np.concatenate([np.flatnonzero(changed.any(axis=1)),
                               np.flatnonzero((dyn < 1).any(axis=1)) * SH_STRIDE])
        cols = np.concatenate([np.flatnonzero(changed.any(axis=0)),
                               np.flatnonzero((dyn < 1).any(axis=0)) * SH_STRIDE])
        if len(rows):
            win = (max(int(cols.min()) - pad, 0), min(int(cols.max()) + pad + 1, Wd),
                   max(int(rows.min()) - pad, 0), min(int(rows.max()) + pad + 1, Hd))
            litf = upsample_lit(lit, Wd, Hd, soft)
            rad[win[2]:win[3], win[0]:win[1]] = shader.shade(buf, litf, win)
        expo = p.exposure * (1 + rng.uniform(-p.flicker, p.flicker))
        nz = np.roll(bank[t % 3], (int(rng.integers(Hd)), int(rng.integers(Wd))), axis=(0, 1))
        img = to_srgb8(rad, nz, gain=expo if vig is None else vig * np.float32(expo), blur=p.blur)
        vw.write(img)
        masks[t] = buf.lab == O.OBJ
        depth[t] = sensor(buf.z, buf.n)
        if t == 0:
            z0_clean = buf.z.copy()
        Jc = p.joints_world[t] @ p.R_cw.T + p.t_cw
        uv = cam.project(Jc)
        inside = (Jc[:, 2] > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] <= Wd - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= Hd - 1)
        hand_seen.append(bool(inside.any() or (buf.lab == HAND).any()))
    vw.close()
    return depth, masks, hand_seen, z0_clean


def write_clip(p, rng_render, out_dir, name, set_name, seed, idx):
    depth, masks, hand_seen, z0 = render_clip(p, rng_render, out_dir, name)
    cam = p.cam
    save_npz(os.path.join(out_dir, name + ".depth.npz"), depth=depth)
    save_npz(os.path.join(out_dir, name + ".masks.npz"), masks=masks)
    ok, png = cv2.imencode(".png", masks[0] * 255)
    with open(os.path.join(out_dir, name + ".mask0.png"), "wb") as f:
        f.write(png.tobytes())

    # ------------------------------------------------ sidecar (noisy joints, as a hand tracker)
    nrng = np.random.default_rng([seed, SET_ID[set_name], idx, 99])
    hands = []
    for t in range(p.T):
        Jc = p.joints_world[t] @ p.R_cw.T + p.t_cw
        noisy = Jc + nrng.normal(0, p.joint_noise, Jc.shape)
        if not hand_seen[t]:
            continue
        noisy = np.round(noisy, 6)
        uv = cam.project(noisy)
        hands.append({"frame": t, "side": p.side, "joints_cam": _rows(noisy, 6), "joints_uv": _rows(uv, 4)})
    side = {"intrinsics": cam.intrinsics(), "fps": FPS, "instruction": p.instruction, "action": p.action,
            "object": p.object_word, "depth": name + ".depth.npz", "hands": hands}
    with open(os.path.join(out_dir, name + ".json"), "w") as f:
        json.dump(side, f, separators=(",", ":"))

    # ------------------------------------------------ ground truth
    c = p.contact
    Jc = p.joints_world[c] @ p.R_cw.T + p.t_cw
    R, origin = H.gripper_frame(Jc, p.side, p.pair)
    q = quat_wxyz_from_rot(R)
    tip_ids = [4, H.TIP[p.finger]]
    mid_c = p.R_cw @ p.contact_mid + p.t_cw
    cuv = cam.project(mid_c[None])[0]
    u, v = int(round(cuv[0])), int(round(cuv[1]))
    zs = float(z0[v, u]) if (0 <= u < cam.W and 0 <= v < cam.H and np.isfinite(z0[v, u])) else float(mid_c[2])
    surf = np.array([(cuv[0] - cam.cx) * zs / cam.fx, (cuv[1] - cam.cy) * zs / cam.fy, zs])
    pts_c = [p.R_cw @ q_ + p.t_cw for q_ in p.contact_points]
    obj_ctr0 = p.t_obj[0]
    motion_mm = [round(float(np.linalg.norm(p.t_obj[t] - obj_ctr0) * 1000), 3) for t in range(p.T)]
    n_palm = H.palm_normal(Jc, p.side)
    gt = {
        "contact_frame": int(c),
        "contact_uv": _r(cuv, 3),
        # the conventions' contact_xyz: contact_uv back-projected with the depth of the (static) scene
        "contact_xyz": _r(surf, 6),
        "contact_quat_wxyz": _r(q, 8),
        "finger_pair": p.pair,
        "object_mask_frame0": name + ".mask0.png",
        "object_kind": p.obj.kind,
        "functional_part": bool(p.obj.functional),
        "fingertips_uv_contact": _rows(cam.project(Jc[tip_ids]), 3),
        "object_masks": name + ".masks.npz",
        # ---- extras
        "hand_side": p.side,
        "fingertips_xyz_contact": _rows(Jc[tip_ids], 6),
        "contact_points_xyz": _rows(pts_c, 6),
        "contact_xyz_surface": _r(surf, 6),
        "contact_midpoint_xyz": _r(mid_c, 6),
        "grasp_center_xyz": _r(origin, 6),
        "palm_normal_cam": _r(n_palm, 6),
        "hold_frames": int(p.hold),
        "lift_frame": int(p.lift_frame),
        "approach_start_frame": int(p.s0),
        "frames": int(p.T),
        "fps": FPS,
        "motion": p.motion,
        "object_motion_mm": motion_mm,
        "tip_surface_offset_m": 0.004,
        "set": set_name,
        "seed": int(seed),
        "index": int(idx),
        "camera": {k: round(v, 4) for k, v in p.cam_info.items()},
        "notes": "contact_xyz = contact_xyz_surface = back-projection of contact_uv with the clean frame-0 "
                 "depth (the conventions' definition); contact_midpoint_xyz = midpoint of the pair's two "
                 "contact points on the object surface (camera frame), which contact_uv projects",
    }
    with open(os.path.join(out_dir, name + ".gt.json"), "w") as f:
        json.dump(gt, f, indent=1)
    return gt


def clip_name(set_name, seed, idx):
    return f"cr_{set_name}_s{seed}_{idx:03d}"


def kind_for(seed, set_name, idx):
    """Object kinds are dealt in shuffled rounds of all six, so any 6 consecutive clips of a run
    starting at a multiple of 6 cover every kind."""
    kinds = sorted(KIND_WEIGHTS)
    order = np.random.default_rng([seed, SET_ID[set_name], idx // len(kinds), 3]).permutation(len(kinds))
    return kinds[int(order[idx % len(kinds)])]


def plan_for(seed, set_name, idx, size=(640, 480)):
    """The plan (scene, trajectories, labels) of clip idx; the same every time it is asked for."""
    rng = np.random.default_rng([seed, SET_ID[set_name], idx, 1])
    return plan_clip(rng, set_name == "hard", size[0], size[1], kind=kind_for(seed, set_name, idx))


def generate(out_dir, clips, seed, set_name="easy", size=(640, 480), start=0, verbose=True):
    try:                      # one BLAS thread: small matrix products, and the machine is shared
        from threadpoolctl import threadpool_limits
        limiter = threadpool_limits(1)
    except ImportError:       # pragma: no cover
        limiter = None
    os.makedirs(out_dir, exist_ok=True)
    W, Hh = size
    names = []
    t0 = time.time()
    for i in range(start, start + clips):
        tc = time.time()
        p = plan_for(seed, set_name, i, (W, Hh))
        rng_r = np.random.default_rng([seed, SET_ID[set_name], i, 2])
        name = clip_name(set_name, seed, i)
        write_clip(p, rng_r, out_dir, name, set_name, seed, i)
        names.append(name)
        if verbose:
            print(f"{name}: {p.obj.kind:6s} {p.motion:5s} {p.side:5s} {p.pair:12s} T={p.T:3d} "
                  f"contact={p.contact:3d} hold={p.hold:2d}  {time.time() - tc:5.1f}s", flush=True)
    del limiter
    if verbose:
        print(f"{len(names)} clips in {time.time() - t0:.1f}s -> {out_dir}", flush=True)
    return names


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--clips", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", choices=("easy", "hard"), default="easy")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--start", type=int, default=0, help="index of the first clip")
    a = ap.parse_args(argv)
    try:
        W, Hh = (int(x) for x in a.size.lower().split("x"))
    except ValueError:
        ap.error("--size must look like 640x480")
    generate(a.out, a.clips, a.seed, a.set, (W, Hh), start=a.start)
    return 0


if __name__ == "__main__":
    sys.exit(main())
