"""Key frames: the contact frame I_c (the grasp closes) and the pre-contact frame I_p.

Two backends, tried in this order by ``auto``:

- ``sidecar`` (``annotated.py``): given hand joints and sensor depth; a tip touches the scene
  remembered from before the hand covered it.
- ``pixels`` (``pixels.py``): no depth; the hands given by the sidecar or estimated per sampled
  frame, the grasp read from the hand's motion and the pixels around the tips.

``events.py`` holds what both share: the tips, smoothing, runs of frames, rest limits raised to the
joints' noise floor, and the frames the pre-contact search looks at. ``verify.py``: the verifier
(a VLM, or none) that the stage runs on the events of both.
"""
from __future__ import annotations

from human2afford.config import KeyframesConfig
from schemas import ClipRecord, KeyframeRecord
from stages.base import EventReject, Registry, Stage
from stages.keyframes.annotated import (CoverCrop, DepthReplay, FrameState, HandCover, SceneMemory, SidecarKeyframes,
                                        joint_noise_m, shape_change, tip_motion, tip_touches)
from stages.keyframes.events import SHAPE_JOINTS, TIP_IDS, runs_of, smooth
from stages.keyframes.pixels import PixelEvent, PixelKeyframes, fill_gaps, shape_2d
from stages.keyframes.verify import VERIFIERS, NoVerifier, make_verifier, reviewed

REGISTRY = Registry("keyframes")
REGISTRY.register("sidecar")(SidecarKeyframes)
REGISTRY.register("pixels")(PixelKeyframes)

__all__ = ["REGISTRY", "KeyframesStage", "SidecarKeyframes", "PixelKeyframes", "VERIFIERS", "NoVerifier",
           "PixelEvent", "DepthReplay", "HandCover", "CoverCrop", "SceneMemory", "FrameState", "TIP_IDS",
           "SHAPE_JOINTS", "fill_gaps", "joint_noise_m", "runs_of", "shape_2d", "shape_change", "smooth",
           "tip_motion", "tip_touches"]


class KeyframesStage(Stage):
    name = "keyframes"
    config_model = KeyframesConfig
    input_model = ClipRecord
    output_model = KeyframeRecord
    registry = REGISTRY

    def __init__(self, config: KeyframesConfig, context):
        super().__init__(config, context)
        self.verifier = make_verifier(config)

    def process_batch(self, records):
        """The backends' events, each then reviewed by the verifier (:func:`reviewed`)."""
        result = super().process_batch(records)
        outputs = []
        for out in result.outputs:
            done = reviewed(self.verifier, self.context, out)
            if isinstance(done, EventReject):
                result.rejects.append(self.reject(out, done.reason, done.detail, done.event_id))
            else:
                outputs.append(done)
        result.outputs = outputs
        return result

    @classmethod
    def validate_config(cls, config: KeyframesConfig) -> None:
        super().validate_config(config)
        make_verifier(config)
