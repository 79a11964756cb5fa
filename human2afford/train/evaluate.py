"""``h2a evaluate``: the model and two baselines on one split, with the paper's metrics.

Baselines (same samples): ``image_centre`` (the centre pixel) and ``mask_centroid`` (the object
mask's centroid); both take the **mean training rotation** (the chordal mean of the training
split's rotations, modulo the gripper's z-symmetry), the best constant rotation a baseline without
a model has.

Metrics are computed in the original pixels of each I_p (predictions are mapped back through the
loader's letterbox). Ground truth per sample (see :mod:`human2afford.train.metrics`): SR and DTM
use the *affordance region* (object mask within ``radius_frac`` of the image diagonal of the
curated contact point), NSS a Gaussian at the contact point; ``sr_object``/``dtm_object`` repeat
SR/DTM against the whole object mask.

Groups: always per ``object_category``; with ``videos`` (a directory of the clips and their
``NAME.gt.json``) also per ``functional_part`` (true: a handle, grip or knob) and per
``object_kind``. When a gt.json has no ``functional_part``, its ``grasp_part`` decides (anything but
``body`` is functional: the synth writes ``handle`` for mugs and ``bar`` for drawer handles).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from human2afford.geometry import matrix_from_quat
from human2afford.loader import AffordanceDataset, LoaderError, build_index, matrix_from_rot6d, normalised_to_uv
from human2afford.scoring import clip_stem, load_ground_truth
from human2afford.train import metrics as M
from human2afford.train.trainer import load_run, to_model_inputs

METHODS = ("model", "image_centre", "mask_centroid")


def _collate(items: list[dict]) -> dict:
    out = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        out[k] = torch.stack(vals) if isinstance(vals[0], torch.Tensor) else vals
    return out


def predict_batch(model, diffusion, text, batch: dict, gen: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Loader batch -> (B, 2) uv in the resized image's pixels, (B, 3, 3) rotations."""
    with torch.no_grad():
        cond = model.condition(*to_model_inputs(batch, text))
        uv_n, r6 = diffusion.sample(model, cond, gen)
    w, h = model.image_size
    return normalised_to_uv(uv_n, w, h).numpy(), matrix_from_rot6d(r6.double()).numpy()


def to_original_uv(uv_resized: np.ndarray, scale: float, pad: np.ndarray) -> np.ndarray:
    return (uv_resized - pad + 0.5) / scale - 0.5


def functional_of(gt: dict) -> bool:
    if "functional_part" in gt:
        return bool(gt["functional_part"])
    return gt.get("grasp_part", "body") != "body"


def _groups(ref, gts: dict | None) -> list[str]:
    keys = [f"object_category={ref.meta.get('object_category') or 'unknown'}"]
    gt = (gts or {}).get(clip_stem(ref.meta["clip_uri"]))
    if gt is not None:
        keys.append(f"functional_part={str(functional_of(gt)).lower()}")
        keys.append(f"object_kind={gt.get('object_kind') or gt.get('object') or 'unknown'}")
    return keys


def evaluate(run_dir: str, data: list[str] | None = None, split: str = "test", where: str | None = None,
             videos: str | None = None, radius_frac: float = 0.05, batch_size: int = 32, seed: int = 0,
             s3_endpoint: str | None = None, progress: bool = False, clip_sample: float | None = 1.0) -> dict:
    """The report of the conventions' ``h2a evaluate --json`` plus ``groups`` and details."""
    from tqdm import tqdm

    cfg, model, diffusion, text = load_run(run_dir, clip_sample)
    if s3_endpoint:
        cfg = cfg.model_copy(update={"s3_endpoint": s3_endpoint})
    storage = cfg.storage()
    data = data or cfg.data
    refs = build_index(data, where if where is not None else cfg.where, split, storage, cfg.split_spec())
    if not refs:
        raise LoaderError(f"no samples in split {split!r}")
    train_refs = build_index(cfg.data, cfg.where, "train", storage, cfg.split_spec())
    mean_r = M.mean_rotation([matrix_from_quat(np.asarray(r.meta["contact_quat_wxyz"])) for r in train_refs])
    gts = load_ground_truth(videos) if videos else None
    ds = AffordanceDataset(refs, cfg.resize(), storage)
    gen = torch.Generator().manual_seed(seed)
    per = {m: [] for m in METHODS}
    details = []
    groups: dict[str, dict[str, list]] = {}
    truth: dict[str, list] = {m: [] for m in (*METHODS, "curated_label")}  # against gt.json, where the clips have it
    t0 = time.perf_counter()
    for start in tqdm(range(0, len(refs), batch_size), disable=not progress, desc="evaluate"):
        idx = range(start, min(start + batch_size, len(refs)))
        batch = _collate([ds[i] for i in idx])
        uv_r, rots = predict_batch(model, diffusion, text, batch, gen)
        for j, i in enumerate(idx):
            ref = refs[i]
            row = ds.reader.row(ref.shard, ref.row)
            mask = M.decode_mask_png(row["mask"])
            h, w = mask.shape
            gt_uv = np.asarray(row["contact_uv"], np.float64)
            gt_r = matrix_from_quat(np.asarray(row["contact_quat_wxyz"]))
            radius = M.region_radius(w, h, radius_frac)
            guesses = {"model": (to_original_uv(uv_r[j], float(batch["scale"][j]), batch["pad"][j].numpy()), rots[j]),
                       "image_centre": (np.array([(w - 1) / 2, (h - 1) / 2]), mean_r),
                       "mask_centroid": (M.mask_centroid(mask), mean_r)}
            detail = {"sample_id": ref.sample_id, "gt_uv": [round(float(x), 2) for x in gt_uv]}
            for m, (uv, r) in guesses.items():
                res = M.point_metrics(uv, mask, gt_uv, radius) | {"rot_err_deg": M.rotation_error(r, gt_r)}
                per[m].append(res)
                detail[m] = {"uv": [round(float(x), 2) for x in uv]} | {k: round(v, 4) for k, v in res.items()}
                for g in _groups(ref, gts):
                    groups.setdefault(g, {k: [] for k in METHODS})[m].append(res)
            gt = (gts or {}).get(clip_stem(ref.meta["clip_uri"]))
            if gt is not None and gt.get("contact_uv") and gt.get("contact_quat_wxyz"):
                true_uv, true_r = np.asarray(gt["contact_uv"], np.float64), matrix_from_quat(np.asarray(gt["contact_quat_wxyz"]))
                # the curated label itself is one more guess here: how far the dataset is from the truth
                for m, (uv, r) in {**guesses, "curated_label": (gt_uv, gt_r)}.items():
                    truth[m].append(M.point_metrics(uv, mask, true_uv, radius) | {"rot_err_deg": M.rotation_error(r, true_r)})
            details.append(detail)
    report = {"samples": len(refs), "model": M.summarise(per["model"]),
              "baselines": {"image_centre": M.summarise(per["image_centre"]),
                            "mask_centroid": M.summarise(per["mask_centroid"])},
              "split": split, "run_dir": str(run_dir), "data": list(data), "radius_frac": radius_frac,
              "diffusion_steps": diffusion.steps, "clip_sample": clip_sample, "seconds": round(time.perf_counter() - t0, 2),
              "groups": {g: {"samples": len(v["model"]), "model": M.summarise(v["model"]),
                             "baselines": {"image_centre": M.summarise(v["image_centre"]),
                                           "mask_centroid": M.summarise(v["mask_centroid"])}}
                         for g, v in sorted(groups.items())},
              "per_sample": details}
    if truth["model"]:
        report["truth"] = {"samples": len(truth["model"]), **{m: M.summarise(v) for m, v in truth.items()}}
    return report


def format_report(report: dict) -> str:
    def line(name, s):
        return (f"{name:<44} {s['sr']:6.3f} {s['nss']:7.3f} {s['dtm']:7.4f} {s['rot_err_deg_median']:9.2f}")
    out = [f"split {report['split']}: {report['samples']} samples",
           f"{'method':<44} {'SR':>6} {'NSS':>7} {'DTM':>7} {'rot med':>9}"]
    out.append(line("model", report["model"]))
    for b, s in report["baselines"].items():
        out.append(line(b, s))
    if "truth" in report:
        out.append(f"-- against the clips' true contact points and rotations (gt.json; {report['truth']['samples']} samples)")
        for m in (*METHODS, "curated_label"):
            out.append(line(f"  {m}", report["truth"][m]))
    for g, v in report["groups"].items():
        out.append(f"-- {g} ({v['samples']} samples)")
        out.append(line("  model", v["model"]))
        for b, s in v["baselines"].items():
            out.append(line(f"  {b}", s))
    return "\n".join(out)
