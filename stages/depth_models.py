"""Metric-depth models as ``depth`` backends (model backends: served by an actor pool, batched).

``depth-anything``: a transformers ``DepthAnythingForDepthEstimation`` with a *metric* head
(Depth Anything V2 Metric, ``depth_estimation_type = "metric"``) from the local ``depth.model_dir``.
The model predicts metres for the camera it was trained with; the clip's intrinsics enter as a
focal rescaling when ``depth.reference_fx_over_width`` names that camera's focal (over the image
width): depth x (fx / width) / reference, the usual canonical-focal correction (Metric3D's), since
the same object seen through a longer lens looks nearer. Inputs are prepared here (resize with
OpenCV, ImageNet normalisation from the model's preprocessor_config.json when present), so neither
PIL nor torchvision is needed.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from human2afford.config import DepthConfig
from human2afford.media import decode_rgb, encode_depth
from schemas import DepthRecord, KeyframeRecord
from stages.base import Reject
from stages.depth import REGISTRY
from stages.models import ModelBackend, missing_packages, missing_path

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")


def weights_missing(model_dir: str | None, setting: str, what: str) -> list[str]:
    """Missing config.json or weights file of a transformers model directory."""
    problems = missing_path(model_dir, what, setting, "config.json")
    if not problems and not any((Path(model_dir).expanduser() / w).exists() for w in WEIGHT_FILES):
        problems.append(f"{what}: no {' or '.join(WEIGHT_FILES)} in {model_dir} ({setting})")
    return problems


def normalisation(model_dir: str) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of the model's preprocessor_config.json (ImageNet's when absent)."""
    path = Path(model_dir).expanduser() / "preprocessor_config.json"
    cfg = json.loads(path.read_text()) if path.exists() else {}
    return (np.asarray(cfg.get("image_mean", IMAGENET_MEAN), np.float32),
            np.asarray(cfg.get("image_std", IMAGENET_STD), np.float32))


def model_input(rgb: np.ndarray, short_side: int, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (3, h, w) float32, shorter side ``short_side``, both sides multiples
    of 14 (the ViT patch), aspect kept as DPT's ``keep_aspect_ratio`` does."""
    h, w = rgb.shape[:2]
    scale = short_side / min(h, w)
    nh, nw = (max(14, int(round(s * scale / 14)) * 14) for s in (h, w))
    x = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_CUBIC).astype(np.float32) / 255.0
    return np.ascontiguousarray(((x - mean) / std).transpose(2, 0, 1))


@REGISTRY.register("depth-anything")
class DepthAnythingDepth(ModelBackend):
    """Depth of I_p and I_c from a metric Depth Anything model: two model inputs per record."""

    config: DepthConfig

    def requirements(self) -> list[str]:
        problems = missing_packages("transformers") + weights_missing(
            self.config.model_dir, "depth.model_dir", "Depth Anything weights")
        if not problems:
            kind = json.loads((Path(self.config.model_dir).expanduser() / "config.json").read_text()).get(
                "depth_estimation_type", "relative")
            if kind != "metric":
                problems.append(f"{self.config.model_dir} is a {kind} depth model; depth-anything needs a metric one "
                                "(Depth-Anything-V2-Metric-*)")
        return problems

    @property
    def source(self) -> str:
        return f"{self.name}:{Path(self.config.model_dir).expanduser().name}"

    def load(self, device: str) -> None:
        import torch
        from transformers import DepthAnythingForDepthEstimation

        self.torch, self.device = torch, device
        self.model = DepthAnythingForDepthEstimation.from_pretrained(self.config.model_dir).to(device).eval()

    def prepare(self, record: KeyframeRecord) -> list[np.ndarray]:
        mean, std = normalisation(self.config.model_dir)
        return [model_input(decode_rgb(png), self.config.input_size, mean, std) for png in (record.rgb_p, record.rgb_c)]

    def batch_infer(self, items: list[np.ndarray]) -> list[np.ndarray]:
        """(3, h, w) inputs -> (h, w) float32 metres; inputs of one size run as one batch."""
        out: list[Any] = [None] * len(items)
        by_shape: dict[tuple, list[int]] = {}
        for i, x in enumerate(items):
            by_shape.setdefault(x.shape, []).append(i)
        with self.torch.inference_mode():
            for indices in by_shape.values():
                batch = self.torch.from_numpy(np.stack([items[i] for i in indices])).to(self.device)
                depth = self.model(pixel_values=batch).predicted_depth.float().cpu().numpy()
                for i, d in zip(indices, depth):
                    out[i] = d
        return out

    def finish(self, record: KeyframeRecord, outputs: list[np.ndarray]) -> list[DepthRecord]:
        scale = self._focal_scale(record)
        p, c = (cv2.resize(d, (record.width, record.height), interpolation=cv2.INTER_LINEAR) * scale for d in outputs)
        if not (p > 0).any():
            raise Reject(f"{self.source} gave no positive depth for frame {record.pre_contact_frame}")
        return [DepthRecord.extend(record, depth_p=encode_depth(p), depth_c=encode_depth(c),
                            depth_source=self.source)]

    def _focal_scale(self, record: KeyframeRecord) -> float:
        ref = self.config.reference_fx_over_width
        if ref is None:
            return 1.0
        if record.fx is None:
            raise Reject("no camera intrinsics to rescale the model's metric depth (depth.reference_fx_over_width is set)")
        return float(record.fx) / record.width / ref
