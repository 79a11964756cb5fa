"""The hand at I_c (and I_p). ``sidecar``: the given joints (HaMeR + MANO or the bundled MediaPipe
model register here as further backends)."""
from __future__ import annotations

from human2afford.config import HandConfig
from schemas import HandRecord, MaskRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import hands_by_frame

REGISTRY = Registry("hand")


@REGISTRY.register("sidecar")
class SidecarHand(Backend):
    def unsupported(self, record: MaskRecord) -> str | None:
        return None if record.hands else "needs sidecar hands"

    def process(self, record: MaskRecord) -> list[HandRecord]:
        c, p = record.contact_frame, record.pre_contact_frame
        hands = hands_by_frame(record, record.hand_side)
        if c not in hands:
            raise Reject(f"no {record.hand_side} hand annotated at contact frame {c}")
        hand, at_p = hands[c], hands.get(p)
        return [HandRecord(
            **record.model_dump(), joints_cam_c=hand.joints_cam.ravel().tolist(),
            joints_uv_c=hand.joints_uv.ravel().tolist(),
            joints_cam_p=at_p.joints_cam.ravel().tolist() if at_p else None,
            joints_uv_p=at_p.joints_uv.ravel().tolist() if at_p else None,
            hand_source=self.name)]


class HandStage(Stage):
    name = "hand"
    config_model = HandConfig
    input_model = MaskRecord
    output_model = HandRecord
    registry = REGISTRY
