"""Metric-depth models as ``depth`` backends (model backends: served by an actor pool, batched).

``metric3d``: Metric3D v2 from its ONNX export or a local clone (see :class:`Metric3dDepth`); the
clip's focal enters through Metric3D's canonical camera (depth x fx' / 1000).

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
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from human2afford.config import DepthConfig, Metric3dConfig
from human2afford.media import decode_rgb, encode_depth
from schemas import DepthRecord, KeyframeRecord
from stages.base import Reject
from stages.common import intrinsics
from stages.models import ModelBackend, hub_missing, load_hub_model, missing_packages, missing_path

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


class DepthAnythingDepth(ModelBackend):
    """Depth of I_p and I_c from a metric Depth Anything model: two model inputs per record."""

    config: DepthConfig
    needs = ("a metric Depth Anything V2 transformers directory (e.g. depth-anything/Depth-Anything-V2-Metric-"
             "Indoor-Small-hf from the Hugging Face hub) in depth.model_dir")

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


# --- Metric3D v2 ---------------------------------------------------------------------------------
# Metric3D predicts depth for a canonical camera of focal 1000 px; its hubconf.py example and the
# repo's onnx/test_onnx.py prepare a frame so: resize keeping the aspect to fit the network input
# (616 x 1064 for the ViT models, 544 x 1216 for ConvNeXt), pad to it with the ImageNet mean (0-255),
# normalise; after the network, un-pad, resize to the frame and multiply by fx' / 1000, fx' the
# focal of the *resized* frame (fx x scale: "scale intrinsic, hold depth").
METRIC3D_MEAN = np.array([123.675, 116.28, 103.53], np.float32)
METRIC3D_STD = np.array([58.395, 57.12, 57.375], np.float32)
CANONICAL_FOCAL_PX = 1000.0
METRIC3D_INPUT_HW = {"vit": (616, 1064), "convnext": (544, 1216)}


def metric3d_input_hw(cfg: Metric3dConfig) -> tuple[int, int]:
    """(height, width) of the network input: the configured one, else the model family's."""
    if cfg.input_hw:
        return int(cfg.input_hw[0]), int(cfg.input_hw[1])
    name = Path(cfg.onnx).name if cfg.onnx else cfg.model
    return METRIC3D_INPUT_HW["convnext" if "convnext" in name.lower() else "vit"]


@dataclass(frozen=True)
class CanonicalLayout:
    """Where a (h, w) frame lies in the network input: resized by ``scale`` to ``size`` (h', w'),
    then padded by ``pad`` (top, bottom, left, right) pixels."""

    scale: float
    size: tuple[int, int]
    pad: tuple[int, int, int, int]

    @classmethod
    def of(cls, h: int, w: int, input_hw: tuple[int, int]) -> "CanonicalLayout":
        scale = min(input_hw[0] / h, input_hw[1] / w)
        nh, nw = int(h * scale), int(w * scale)
        ph, pw = input_hw[0] - nh, input_hw[1] - nw
        return cls(scale, (nh, nw), (ph // 2, ph - ph // 2, pw // 2, pw - pw // 2))

    def metres(self, canonical: np.ndarray, fx: float, h: int, w: int) -> np.ndarray:
        """(h', w') canonical-camera depth -> (h, w) float32 metres for a camera of focal ``fx``."""
        depth = cv2.resize(canonical, (w, h), interpolation=cv2.INTER_LINEAR)
        return depth * np.float32(fx * self.scale / CANONICAL_FOCAL_PX)


def pad_to_input(resized: np.ndarray, input_hw: tuple[int, int]) -> np.ndarray:
    """(h', w', 3) uint8 RGB -> (3, H, W) float32 0-255, centred, padded with the ImageNet mean."""
    ph, pw = input_hw[0] - resized.shape[0], input_hw[1] - resized.shape[1]
    padded = cv2.copyMakeBorder(resized.astype(np.float32), ph // 2, ph - ph // 2, pw // 2, pw - pw // 2,
                                cv2.BORDER_CONSTANT, value=METRIC3D_MEAN.tolist())
    return np.ascontiguousarray(padded.transpose(2, 0, 1))


def unpad(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) network output -> the (h', w') part where the frame lies (centred, as padded)."""
    top, left = (depth.shape[0] - size[0]) // 2, (depth.shape[1] - size[1]) // 2
    return np.ascontiguousarray(depth[top:top + size[0], left:left + size[1]], np.float32)


class Metric3dDepth(ModelBackend):
    """Depth of I_p and I_c from Metric3D v2: its ONNX export through onnxruntime
    (``depth.metric3d.onnx``), or the hub model of a local clone with the user's checkpoint
    (``depth.metric3d.repo_dir`` + ``checkpoint``). Frames of any size are laid out in the fixed
    network input (:class:`CanonicalLayout`), so every item of a batch has one shape."""

    config: DepthConfig
    needs = ("Metric3D v2: its ONNX export in depth.metric3d.onnx (onnx/metric3d_onnx_export.py of "
             "github.com/YvanYin/Metric3D; pip install onnxruntime, or onnxruntime-gpu), or a clone of that repo in "
             "depth.metric3d.repo_dir with metric_depth_vit_{small,large,giant2}_800k.pth (huggingface.co/JUGGHM/"
             "Metric3D) in depth.metric3d.checkpoint (the clone's hubconf needs torchvision and mmengine)")

    @property
    def m3d(self) -> Metric3dConfig:
        return self.config.metric3d

    def requirements(self) -> list[str]:
        cfg = self.m3d
        if not cfg.onnx and not cfg.repo_dir:
            return ["Metric3D: set depth.metric3d.onnx (its ONNX export) or depth.metric3d.repo_dir and "
                    "depth.metric3d.checkpoint (a clone of github.com/YvanYin/Metric3D and its .pth)"]
        if cfg.onnx:
            return missing_packages("onnxruntime") + missing_path(cfg.onnx, "Metric3D ONNX export", "depth.metric3d.onnx")
        return hub_missing(cfg.repo_dir, cfg.model, "Metric3D clone (github.com/YvanYin/Metric3D)", "depth.metric3d") + missing_path(cfg.checkpoint, "Metric3D checkpoint", "depth.metric3d.checkpoint")

    @property
    def source(self) -> str:
        """``metric3d-v2-vit-small`` (v1 for the ConvNeXt models), from the model or ONNX file name."""
        name = Path(self.m3d.onnx).stem if self.m3d.onnx else self.m3d.model
        found = re.search(r"(vit_small|vit_large|vit_giant2|convnext_tiny|convnext_large)", name.lower().replace("-", "_"))
        if not found:
            return f"metric3d-v2:{name}"
        size = found.group(1)
        return f"metric3d-{'v1' if size.startswith('convnext') else 'v2'}-{size.replace('_', '-')}"

    # --- the model --------------------------------------------------------------------------
    def load(self, device: str) -> None:
        self.input_hw = metric3d_input_hw(self.m3d)
        if self.m3d.onnx:
            self._load_onnx(device)
        else:
            self._load_hub(device)

    def _load_onnx(self, device: str) -> None:
        import onnxruntime as ort

        wanted = ["CUDAExecutionProvider"] if device.startswith("cuda") else []
        providers = [p for p in wanted if p in ort.get_available_providers()] + ["CPUExecutionProvider"]
        self.session = ort.InferenceSession(str(Path(self.m3d.onnx).expanduser()), providers=providers)
        inp = self.session.get_inputs()[0]
        if isinstance(inp.shape[2], int) and tuple(inp.shape[2:]) != self.input_hw:
            raise ValueError(f"{self.m3d.onnx} takes {inp.shape[2]} x {inp.shape[3]} inputs, not "
                             f"{self.input_hw[0]} x {self.input_hw[1]} (set depth.metric3d.input_hw)")
        self.onnx_batch = inp.shape[0] if isinstance(inp.shape[0], int) else None  # the repo's export: 1
        names = [o.name for o in self.session.get_outputs()]
        self.onnx_output = "pred_depth" if "pred_depth" in names else names[0]
        self.run_network = self._run_onnx

    def _load_hub(self, device: str) -> None:
        import torch

        self.torch, self.device = torch, device
        model = load_hub_model(self.m3d.repo_dir, self.m3d.model, pretrain=False)  # the weights: the user's checkpoint
        state = torch.load(str(Path(self.m3d.checkpoint).expanduser()), map_location="cpu", weights_only=False)
        state = state.get("model_state_dict", state) if isinstance(state, dict) else state
        # strict=False as hubconf.py loads it; but a checkpoint of another model matches nothing
        result = model.load_state_dict(state, strict=False)
        if len(result.missing_keys) == len(model.state_dict()):
            raise ValueError(f"{self.m3d.checkpoint} holds none of {self.m3d.model}'s parameters")
        self.model = model.to(device).eval()
        self.mean = torch.tensor(METRIC3D_MEAN, device=device).view(1, 3, 1, 1)
        self.std = torch.tensor(METRIC3D_STD, device=device).view(1, 3, 1, 1)
        self.run_network = self._run_hub

    def _run_onnx(self, batch: np.ndarray) -> np.ndarray:
        """(B, 3, H, W) float32 0-255 -> (B, H, W) canonical depth; the export normalises inside."""
        step = self.onnx_batch or len(batch)
        name = self.session.get_inputs()[0].name
        out = [self.session.run([self.onnx_output], {name: batch[i:i + step]})[0] for i in range(0, len(batch), step)]
        return np.concatenate(out).reshape(len(batch), *batch.shape[2:])

    def _run_hub(self, batch: np.ndarray) -> np.ndarray:
        """(B, 3, H, W) float32 0-255 -> (B, H, W): ``model.inference({'input': normalised})``."""
        with self.torch.inference_mode():
            x = (self.torch.from_numpy(batch).to(self.device) - self.mean) / self.std
            pred_depth, _confidence, _output = self.model.inference({"input": x})
            return pred_depth.float().reshape(len(batch), *batch.shape[2:]).cpu().numpy()

    # --- the three steps ----------------------------------------------------------------------
    def prepare(self, record: KeyframeRecord) -> list[np.ndarray]:
        """I_p and I_c resized into the network input: (h', w', 3) uint8 each (padded in the pool)."""
        layout = CanonicalLayout.of(record.height, record.width, metric3d_input_hw(self.m3d))
        return [cv2.resize(decode_rgb(png), layout.size[::-1], interpolation=cv2.INTER_LINEAR)
                for png in (record.rgb_p, record.rgb_c)]

    def batch_infer(self, items: list[np.ndarray]) -> list[np.ndarray]:
        """(h', w', 3) uint8 frames -> (h', w') float32 canonical-camera depth, one network batch."""
        batch = np.stack([pad_to_input(x, self.input_hw) for x in items])
        depth = self.run_network(batch)
        return [unpad(d, x.shape[:2]) for d, x in zip(depth, items)]

    def finish(self, record: KeyframeRecord, outputs: list[np.ndarray]) -> list[DepthRecord]:
        fx = intrinsics(record).fx
        layout = CanonicalLayout.of(record.height, record.width, metric3d_input_hw(self.m3d))
        p, c = (np.clip(layout.metres(d, fx, record.height, record.width), 0, self.m3d.max_depth_m) for d in outputs)
        if not (p > 0).any():
            raise Reject(f"{self.source} gave no positive depth for frame {record.pre_contact_frame}")
        return [DepthRecord(**record.model_dump(), depth_p=encode_depth(p), depth_c=encode_depth(c),
                            depth_source=self.source)]
