"""The final training-sample records (conventions: "Output: the training sample record")."""
from __future__ import annotations

from human2afford.config import DatasetConfig, digest
from human2afford.media import decode_rgb, encode_rgb
from schemas import ContactRecord, TrainingSample
from stages.base import Backend, Registry, Stage
from stages.common import intrinsics

REGISTRY = Registry("dataset")


def sample_id(r, chain_key: str) -> str:
    """Deterministic: the clip, the event and its frames, and the key of every stage that shaped it."""
    return digest({"clip": r.clip_id, "event": r.event_index, "p": r.pre_contact_frame,
                   "c": r.contact_frame, "config": chain_key}, 24)


def sample_rgb(png: bytes, config) -> bytes:
    """I_p as stored: the PNG as it came, or re-encoded as JPEG (``rgb_format``, ``jpeg_quality``)."""
    return png if config.rgb_format == "png" else encode_rgb(decode_rgb(png), "jpeg", config.jpeg_quality)


@REGISTRY.register("default")
class TrainingSampleWriter(Backend):
    config: DatasetConfig

    def process(self, r: ContactRecord) -> list[TrainingSample]:
        k = intrinsics(r)
        rgb = sample_rgb(r.rgb_p, self.config)
        return [TrainingSample(
            sample_id=sample_id(r, self.context.chain_key),
            source=r.source, clip_uri=r.clip_uri, pre_contact_frame=r.pre_contact_frame,
            contact_frame=r.contact_frame, instruction=r.instruction, action=r.action,
            object_category=r.object_category, width=r.width, height=r.height, rgb=rgb, depth=r.depth_p,
            mask=r.mask_p, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, contact_uv=r.contact_uv, contact_xyz=r.contact_xyz,
            contact_quat_wxyz=r.quat_wxyz, finger_pair=r.finger_pair, hand_side=r.hand_side,
            depth_source=r.depth_source, mask_source=r.mask_source, hand_source=r.hand_source,
            track_source=r.track_source, keyframe_source=r.keyframe_source,
            intrinsics_source=r.intrinsics_source, contact_xyz_source=r.contact_xyz_source,
            instruction_source=r.instruction_source, clip_id=r.clip_id,
            event_index=r.event_index, grasp_centre_cam=r.grasp_centre_cam, gmm_components=r.gmm_components,
            contact_support=r.contact_support)]


class DatasetStage(Stage):
    name = "dataset"
    config_model = DatasetConfig
    input_model = ContactRecord
    output_model = TrainingSample
    registry = REGISTRY
