"""Batch throughput of the model pools with random weights at the models' real sizes (each model
class built from its default config): ``python -m workers.bench_pools [--device cuda] [--batch 8]``.

Prints one JSON line per backend: items per second through one pool actor, after one warm-up batch.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _depth_anything(root: Path) -> dict:
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation

    DepthAnythingForDepthEstimation(DepthAnythingConfig(depth_estimation_type="metric", max_depth=20)).save_pretrained(root / "da")
    return {"stage": "depth", "backend": "depth-anything", "set": [f"depth.model_dir={root / 'da'}"]}


def _grounded_sam2(root: Path) -> dict:
    from transformers import BertTokenizer, GroundingDinoConfig, GroundingDinoForObjectDetection, Sam2Config, Sam2Model

    GroundingDinoForObjectDetection(GroundingDinoConfig()).save_pretrained(root / "gd")
    (root / "gd" / "vocab.txt").write_text("\n".join(["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "object", "mug"]) + "\n")
    BertTokenizer(str(root / "gd" / "vocab.txt")).save_pretrained(root / "gd")
    Sam2Model(Sam2Config()).save_pretrained(root / "sam2")
    return {"stage": "mask", "backend": "grounded-sam2",
            "set": [f"mask.grounding_dino_dir={root / 'gd'}", f"mask.sam2_dir={root / 'sam2'}", "mask.box_threshold=0",
                    "mask.box_reach_palms=100"]}


BUILDERS = {"depth-anything": _depth_anything, "grounded-sam2": _grounded_sam2}


def _items(spec: dict, cfg, n: int, size: tuple[int, int]) -> list:
    from stages.mask.models import GroundingItem
    from stages.depth_models import IMAGENET_MEAN, IMAGENET_STD, model_input

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]
    if spec["backend"] == "depth-anything":
        mean, std = np.asarray(IMAGENET_MEAN, np.float32), np.asarray(IMAGENET_STD, np.float32)
        return [model_input(f, cfg.depth.input_size, mean, std) for f in frames]
    return [GroundingItem(f, "mug .", np.array([size[0] / 2, size[1] / 2]), 1e6, None) for f in frames]


def main(argv: list[str] | None = None) -> int:
    import ray

    from human2afford.config import load_config
    from human2afford.dag import STAGES, stage_keys
    from workers.pools import PoolClient, start_pools

    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", choices=list(BUILDERS), action="append")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--num-gpus", type=float, default=0.0)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--items", type=int, default=16)
    ap.add_argument("--size", default="640x480", help="frame WxH")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.split("x"))
    ray.init(include_dashboard=False, log_to_driver=False)
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.backend or list(BUILDERS):
            spec = BUILDERS[name](Path(tmp))
            cfg = load_config(None, [f"{spec['stage']}.backend={name}", *spec["set"],
                                     f"run.pool.device={args.device}", f"run.pool.num_gpus={args.num_gpus}",
                                     f"run.pool.batch_size={args.batch}"])
            pools = start_pools(cfg, stage_keys(cfg), STAGES)
            client = PoolClient(pools.actors[f"{spec['stage']}/{name}"], cfg.run.pool)
            items = _items(spec, cfg, args.items, size)
            client(items[:args.batch])  # warm-up
            started = time.perf_counter()
            client(items)
            seconds = time.perf_counter() - started
            (stats,) = pools.stats()[f"{spec['stage']}/{name}"]
            pools.close()
            print(json.dumps({"backend": name, "device": stats["device"], "frame": args.size, "batch": args.batch,
                              "items": len(items), "items_per_s": round(len(items) / seconds, 3),
                              "load_s": round(stats["load_s"], 2)}), flush=True)
    ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
