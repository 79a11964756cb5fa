"""The keyframes verifier: what a VLM (or nobody) says about each event a keyframes backend keeps.

The stage runs it on the outputs of either backend (given hands with sensor depth, or pixels), so
``verifier = "vlm"`` means the same on both. ``none`` keeps every event as found; ``vlm``
(``stages/vlm.py``) drops the events the model says are no grasp, or (``vlm.task = "select"``)
moves I_c and I_p to the frames the model picks, and fills the clip description the sidecar left
empty.
"""
from __future__ import annotations

from human2afford.config import ConfigError, KeyframesConfig, digest
from human2afford.media import encode_rgb
from schemas import KeyframeRecord
from stages.base import EventReject, StageContext
from stages.common import read_rgb_frames
from stages.vlm import Candidate, VlmVerifier, described


class NoVerifier:
    """The offline default: the backend's evidence stands."""

    def __init__(self, config: KeyframesConfig):
        self.config = config

    def review(self, record, event) -> tuple[Candidate | None, str | None]:
        """(the event as it stays, None), or (None, why it is dropped)."""
        return Candidate.of(event), None

    def description(self, record, event) -> dict[str, str]:
        """What the verifier says the kept event shows (instruction, action, object_category)."""
        return {}


VERIFIERS = {"none": NoVerifier, "vlm": VlmVerifier}


def make_verifier(config: KeyframesConfig):
    try:
        return VERIFIERS[config.verifier](config)
    except KeyError:
        raise ConfigError(f"unknown keyframes verifier {config.verifier!r}; known: {', '.join(VERIFIERS)}") from None


def reviewed(verifier, context: StageContext, out: KeyframeRecord) -> KeyframeRecord | EventReject:
    """``out`` as the verifier leaves it: described, its frames moved where the VLM picked them
    (a new event id, I_p and I_c re-read), or the reject row of a dropped event."""
    kept, why = verifier.review(out, out)
    if kept is None:
        return EventReject(why, out.event_id)
    update = described(out, verifier.description(out, out))
    if (kept.pre, kept.contact) != (out.pre_contact_frame, out.contact_frame):
        rgb = read_rgb_frames(context, out, [kept.pre, kept.contact])
        update |= {"pre_contact_frame": kept.pre, "contact_frame": kept.contact,
                   "rgb_p": encode_rgb(rgb[kept.pre]), "rgb_c": encode_rgb(rgb[kept.contact]),
                   "event_id": digest({"clip": out.clip_id, "side": kept.side, "p": kept.pre, "c": kept.contact})}
    return out.model_copy(update=update)
