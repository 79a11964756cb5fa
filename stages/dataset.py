"""The final training-sample records (conventions: "Output: the training sample record")."""
from __future__ import annotations

import numpy as np

from human2afford.config import DatasetConfig, digest
from human2afford.media import decode_rgb, encode_rgb
from schemas import ContactRecord, TrainingSample
from stages.base import Backend, Registry, Stage
from stages.common import intrinsics

REGISTRY = Registry("dataset")
# a GMM fitted to fewer tracked object points than this in the finger region is less sure of its mean
FULL_SUPPORT_POINTS = 8
# the stages' evidence fields (schemas/records.py); a converter's records may carry none of them
EVIDENCE = ("hand_evidence", "grasp_evidence", "camera_evidence", "mask_evidence")


def sample_id(r, chain_key: str) -> str:
    """Deterministic: the clip, the event and its frames, and the key of every stage that shaped it."""
    return digest({"clip": r.clip_id, "event": r.event_index, "p": r.pre_contact_frame,
                   "c": r.contact_frame, "config": chain_key}, 24)


def sample_rgb(png: bytes, config) -> bytes:
    """I_p as stored: the PNG as it came, or re-encoded as JPEG (``rgb_format``, ``jpeg_quality``)."""
    return png if config.rgb_format == "png" else encode_rgb(decode_rgb(png), "jpeg", config.jpeg_quality)


def confidence(r) -> float:
    """How sure the pipeline is of a sample, in [0, 1]: the product of the evidence its stages saw
    (``hand_evidence``, ``grasp_evidence``, ``camera_evidence``, ``mask_evidence``, each 1 when
    unambiguous) and the GMM's support in the finger region (tracked object points there, up to
    ``FULL_SUPPORT_POINTS``). A product, so that one weak link (a hand seen in few frames, an object
    that barely moved) is enough to lower it. (Occluded track points say nothing here: the hand
    covers the grasped part at contact by nature.)"""
    terms = [getattr(r, name, 1.0) for name in EVIDENCE]
    if getattr(r, "gmm_components", 0):
        terms.append(min(1.0, r.contact_support / FULL_SUPPORT_POINTS))
    return float(np.clip(np.prod(terms), 0.0, 1.0))


def build_sample(r, chain_key: str, config, **fields) -> TrainingSample:
    """The sample row of an event record ``r`` (human or converted): what every source shares comes
    from ``r``; ``fields`` give what a source fills its own way."""
    row = dict(
        sample_id=sample_id(r, chain_key), source=r.source, clip_uri=r.clip_uri,
        pre_contact_frame=r.pre_contact_frame, contact_frame=r.contact_frame, instruction=r.instruction,
        action=r.action, object_category=r.object_category, width=r.width, height=r.height,
        rgb=sample_rgb(r.rgb_p, config), depth=r.depth_p, mask=r.mask_p, fx=r.fx, fy=r.fy, cx=r.cx, cy=r.cy,
        contact_uv=r.contact_uv, contact_xyz=r.contact_xyz, contact_quat_wxyz=r.quat_wxyz,
        depth_source=r.depth_source, mask_source=r.mask_source, keyframe_source=r.keyframe_source,
        intrinsics_source=r.intrinsics_source, clip_id=r.clip_id, event_index=r.event_index,
        confidence=confidence(r))
    return TrainingSample(**{**row, **fields})


@REGISTRY.register("default")
class TrainingSampleWriter(Backend):
    config: DatasetConfig

    def process(self, r: ContactRecord) -> list[TrainingSample]:
        k = intrinsics(r)
        return [build_sample(
            r, self.context.chain_key, self.config, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy,
            finger_pair=r.finger_pair, hand_side=r.hand_side, hand_source=r.hand_source,
            track_source=r.track_source, contact_xyz_source=r.contact_xyz_source,
            instruction_source=r.instruction_source, grasp_centre_cam=r.grasp_centre_cam,
            gmm_components=r.gmm_components, contact_support=r.contact_support)]


class DatasetStage(Stage):
    name = "dataset"
    config_model = DatasetConfig
    input_model = ContactRecord
    output_model = TrainingSample
    registry = REGISTRY
