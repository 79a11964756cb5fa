"""GroundingDINO's and SAM2's oracle stand-ins, loaded as transformers models are: directories with
a ``config.json`` whose ``auto_map`` names the modelling code shipped beside it
(``mask.trust_remote_code``), the weights, and (the detector) a real BERT tokenizer.

The detector's ``forward(pixel_values, pixel_mask, input_ids, attention_mask, ...)`` answers the
target's true box in the frame it is shown (``pred_boxes`` centre-size over the image, ``logits``
over the prompt's tokens; a second, far-off query scores low); SAM2's ``forward(pixel_values,
input_boxes, input_points, input_labels, multimask_output)`` answers ``pred_masks``: the target's
true visible mask at a quarter of its input. The backend's resizing, box choice by the hand's
prior, prompts, carrying to I_p and hand removal are what is under test.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

MODELLING = '''"""Oracle stand-ins (written by human2afford.oracles): they answer from a synthetic clip's truth."""
from human2afford.oracles.grounding import (OracleDetector, OracleDetectorConfig, OracleSam,  # noqa: F401
                                            OracleSamConfig)
'''
VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "object", "the", "of"]


def _pixels_to_rgb(pixels: np.ndarray) -> np.ndarray:
    """(3, h, w) ImageNet-normalised (as the backend normalises) -> (h, w, 3) float 0-255."""
    from stages.mask.models import MEAN, STD

    return (pixels.transpose(1, 2, 0) * STD + MEAN) * 255.0


def _shared():
    import torch
    from transformers import PretrainedConfig, PreTrainedModel
    from transformers.utils import ModelOutput

    class OracleConfigBase(PretrainedConfig):
        def __init__(self, truth: str = "", errors: dict | None = None, **kwargs):
            super().__init__(**kwargs)
            self.truth, self.errors = truth, errors or {}

    class OracleBase(PreTrainedModel):
        main_input_name = "pixel_values"

        def __init__(self, config):
            super().__init__(config)
            self.weight = torch.nn.Parameter(torch.zeros(1), requires_grad=False)
            self._index = None
            self.post_init()

        def _init_weights(self, module):
            pass

        @property
        def index(self):
            from human2afford.oracles.truth import TruthIndex

            if self._index is None:
                self._index = TruthIndex.of(self.config.truth)
            return self._index

        @property
        def errors(self):
            from human2afford.oracles.errors import OracleErrors

            return OracleErrors(**self.config.errors)

    return torch, ModelOutput, OracleConfigBase, OracleBase


_CLASSES: dict = {}


def _classes():
    if _CLASSES:
        return _CLASSES
    torch, ModelOutput, OracleConfigBase, OracleBase = _shared()
    from dataclasses import dataclass

    from human2afford.oracles.errors import moved_boundary, rng_for

    @dataclass
    class DetectorOutput(ModelOutput):
        logits: "torch.Tensor" = None
        pred_boxes: "torch.Tensor" = None

    @dataclass
    class SamOutput(ModelOutput):
        pred_masks: "torch.Tensor" = None
        iou_scores: "torch.Tensor" = None

    class OracleDetectorConfig(OracleConfigBase):
        model_type = "h2a_oracle_detector"

    class OracleSamConfig(OracleConfigBase):
        model_type = "h2a_oracle_sam"

        def __init__(self, image_size: int = 1024, **kwargs):
            super().__init__(**kwargs)
            self.image_size = image_size

    class OracleDetector(OracleBase):
        config_class = OracleDetectorConfig

        def forward(self, pixel_values=None, input_ids=None, attention_mask=None, pixel_mask=None, **kwargs):
            px = pixel_values.detach().cpu().numpy()
            b, t = px.shape[0], input_ids.shape[1]
            logits = np.full((b, 2, t), -10.0, np.float32)
            boxes = np.tile(np.array([0.02, 0.02, 0.01, 0.01], np.float32), (b, 2, 1))
            for i in range(b):
                clip, frame = self.index.find(_pixels_to_rgb(px[i]))
                box = clip.box(frame)
                if box is None:
                    continue
                e = self.errors
                if e.box_px:
                    box = box + rng_for(e, "box", clip.stem, frame).uniform(-e.box_px, e.box_px, 4)
                h, w = clip.masks.shape[1:]
                x0, y0, x1, y1 = box
                boxes[i, 0] = [(x0 + x1) / 2 / w, (y0 + y1) / 2 / h, (x1 - x0) / w, (y1 - y0) / h]
                logits[i, 0] = 10.0
            return DetectorOutput(logits=torch.from_numpy(logits), pred_boxes=torch.from_numpy(boxes))

    class OracleSam(OracleBase):
        config_class = OracleSamConfig

        def forward(self, pixel_values=None, input_boxes=None, input_points=None, input_labels=None,
                    multimask_output=False, **kwargs):
            px = pixel_values.detach().cpu().numpy()
            s = px.shape[-1] // 4
            out = np.full((len(px), 1, 1, s, s), -10.0, np.float32)
            for i in range(len(px)):
                clip, frame = self.index.find(_pixels_to_rgb(px[i]))
                mask = moved_boundary(clip.masks[frame], self.errors.mask_px)
                small = cv2.resize(mask.astype(np.uint8), (s, s), interpolation=cv2.INTER_NEAREST).astype(bool)
                out[i, 0, 0][small] = 10.0
            return SamOutput(pred_masks=torch.from_numpy(out), iou_scores=torch.ones(len(px), 1, 1))

    _CLASSES.update(OracleDetectorConfig=OracleDetectorConfig, OracleSamConfig=OracleSamConfig,
                    OracleDetector=OracleDetector, OracleSam=OracleSam)
    return _CLASSES


def __getattr__(name):
    if name in ("OracleDetectorConfig", "OracleSamConfig", "OracleDetector", "OracleSam"):
        return _classes()[name]
    raise AttributeError(name)


def write_models(path: Path, truth_dir: Path, errors: dict) -> tuple[Path, Path]:
    """(grounding_dino_dir, sam2_dir) of the stand-ins answering from the clips in ``truth_dir``."""
    from transformers import BertTokenizer
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()
    classes = _classes()
    dirs = []
    for name, config_cls, model_cls, auto in (
            ("grounding-dino-oracle", "OracleDetectorConfig", "OracleDetector", "AutoModelForZeroShotObjectDetection"),
            ("sam2-oracle", "OracleSamConfig", "OracleSam", "AutoModelForMaskGeneration")):
        d = path / name
        d.mkdir(parents=True, exist_ok=True)
        config = classes[config_cls](truth=str(truth_dir), errors=errors)
        config.auto_map = {"AutoConfig": f"modeling_oracle.{config_cls}", auto: f"modeling_oracle.{model_cls}"}
        classes[model_cls](config).save_pretrained(d)
        (d / "modeling_oracle.py").write_text(MODELLING)
        dirs.append(d)
    (dirs[0] / "vocab.txt").write_text("\n".join(VOCAB) + "\n")
    BertTokenizer(str(dirs[0] / "vocab.txt")).save_pretrained(dirs[0])
    return dirs[0], dirs[1]
