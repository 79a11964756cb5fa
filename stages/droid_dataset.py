"""DROID events -> the training-sample records of the conventions (``source = "droid"``).

A parallel-jaw robot gripper has one finger pair: it is written as ``thumb-index`` (the pair a
human pinch grasp maps onto) and ``hand_side = "right"``; ``hand_source`` says the pose came from
the robot's kinematics, ``contact_xyz_source = "kinematics"`` that the contact point is the grasp
point of the kinematics and the calibration (not a back-projection), and no GMM or tracking was
involved (``gmm_components = 0``, ``track_source = "none"``).
"""
from __future__ import annotations

from human2afford.config import DroidDatasetConfig
from schemas import TrainingSample
from schemas.droid import DroidMaskRecord
from stages.base import Backend, Registry, Stage
from stages.dataset import sample_id, sample_rgb

REGISTRY = Registry("droid_dataset")


@REGISTRY.register("default")
class DroidSampleWriter(Backend):
    config: DroidDatasetConfig

    def process(self, r: DroidMaskRecord) -> list[TrainingSample]:
        rgb = sample_rgb(r.rgb_p, self.config)
        return [TrainingSample(
            sample_id=sample_id(r, self.context.chain_key),
            source=r.source, clip_uri=r.clip_uri, pre_contact_frame=r.pre_contact_frame,
            contact_frame=r.contact_frame, instruction=r.instruction, action=r.action,
            object_category=r.object_category, width=r.width, height=r.height, rgb=rgb, depth=r.depth_p,
            mask=r.mask_p, fx=r.fx, fy=r.fy, cx=r.cx, cy=r.cy, contact_uv=r.contact_uv, contact_xyz=r.contact_xyz,
            contact_quat_wxyz=r.quat_wxyz, finger_pair="thumb-index", hand_side="right",
            depth_source=r.depth_source, mask_source=r.mask_source, hand_source="droid-kinematics",
            track_source="none", keyframe_source=r.keyframe_source, intrinsics_source=r.intrinsics_source,
            contact_xyz_source="kinematics",
            instruction_source="droid" if r.instruction else "none", clip_id=r.clip_id, event_index=r.event_index,
            grasp_centre_cam=r.contact_xyz, gmm_components=0, contact_support=0)]


class DroidDatasetStage(Stage):
    name = "droid_dataset"
    config_model = DroidDatasetConfig
    input_model = DroidMaskRecord
    output_model = TrainingSample
    registry = REGISTRY
