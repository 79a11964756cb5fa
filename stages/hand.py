"""The hand at I_c (and I_p).

``sidecar``: the given joints. ``mediapipe``: the joints that the bundled MediaPipe hand model
estimated (keyframes runs it over the sampled frames of a clip without sidecar hands and keeps the
hands from I_p to I_c in the record; at I_c it is run again on the frame itself when the record
lacks them). HaMeR + MANO registers here as a further backend.
"""
from __future__ import annotations

import numpy as np

from human2afford.config import HandConfig
from human2afford.media import decode_rgb
from schemas import HandRecord, MaskRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import Hand, hand_record, hands_by_frame, intrinsics
from stages.hand_models import HamerHand, WilorHand
from stages.keyframes.annotated import joint_noise_m

REGISTRY = Registry("hand")


@REGISTRY.register("sidecar")
class SidecarHand(Backend):
    def unsupported(self, record: MaskRecord) -> str | None:
        return None if record.hands and record.hands_source == "sidecar" else "needs sidecar hands"

    config: HandConfig

    def process(self, record: MaskRecord) -> list[HandRecord]:
        c, p = record.contact_frame, record.pre_contact_frame
        hands = hands_by_frame(record, record.hand_side)
        if c not in hands:
            raise Reject(f"no {record.hand_side} hand annotated at contact frame {c}")
        return [hand_record(record, self._settled(hands, c), hands.get(p), self.name)]

    def _settled(self, hands: dict[int, Hand], c: int) -> Hand:
        """The hand at contact; with joints noisier than ``noise_m`` (a fit, a triangulation), the
        mean over the ``settle_frames`` from contact on (the hand rests there before the object
        moves): each joint's noise shrinks by the square root of their number, and the pose with it."""
        cfg = self.config
        frames = [f for f in range(c, c + cfg.settle_frames) if f in hands]
        if len(frames) < 2 or joint_noise_m(hands) <= cfg.noise_m:
            return hands[c]
        return Hand(c, hands[c].side, np.mean([hands[f].joints_cam for f in frames], axis=0),
                    np.mean([hands[f].joints_uv for f in frames], axis=0))


@REGISTRY.register("mediapipe")
class MediaPipeHand(Backend):
    """The bundled MediaPipe hand model's joints, placed in the camera frame by PnP: the ones
    keyframes estimated with it, else (sidecar hands, or another estimator's) its own estimate on
    I_c."""

    config: HandConfig

    def setup(self) -> None:
        self._model = None

    def process(self, record: MaskRecord) -> list[HandRecord]:
        c, p = record.contact_frame, record.pre_contact_frame
        hands = hands_by_frame(record, record.hand_side) if record.hands_source == self.name else {}
        hand = hands.get(c) or self._estimate(record)
        return [hand_record(record, hand, hands.get(p), self.name)]

    def _estimate(self, record: MaskRecord) -> Hand:
        """Run the model on I_c itself: the record's hand side, the most confident one."""
        if self._model is None:
            from human2afford.handpose import make_estimator
            self._model = make_estimator(self.config.model)
            self._model.setup()
        k = intrinsics(record)
        found = [e for e in self._model.detect(decode_rgb(record.rgb_c), k.as_tuple())
                 if e.side == record.hand_side and e.joints_cam is not None]
        if not found:
            raise Reject(f"hand: no {record.hand_side} hand found at the contact frame {record.contact_frame}")
        best = max(found, key=lambda e: e.score)
        return Hand(record.contact_frame, best.side, np.asarray(best.joints_cam, np.float64),
                    np.asarray(best.joints_uv, np.float64))


class HandStage(Stage):
    name = "hand"
    config_model = HandConfig
    input_model = MaskRecord
    output_model = HandRecord
    registry = REGISTRY

# model backends (after the offline ones: ``auto`` never reaches them; name them in the config)
REGISTRY.register("hamer")(HamerHand)
REGISTRY.register("wilor")(WilorHand)
