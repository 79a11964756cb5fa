"""Named configurations shipped with the package (``--preset NAME``): TOML files beside this module,
read before ``--config`` and ``--set`` so that both refine them.

``paper``: the RoboPCA paper's pipeline, each model where the paper uses it (:data:`PAPER_MODELS`).
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Any


def names() -> list[str]:
    """The presets shipped (their file names without ``.toml``)."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


class UnknownPreset(ValueError):
    """No preset of that name ships; the message lists those that do."""


def preset_path(name: str):
    """The preset's TOML file (a traversable resource); an unknown name lists the known ones."""
    if name not in names():
        raise UnknownPreset(f"unknown preset {name!r}; known: {', '.join(names())}")
    return resources.files(__name__) / f"{name}.toml"


def load_preset(name: str) -> dict[str, Any]:
    """The preset's sections as a dict (validated later, with the rest of the config)."""
    return tomllib.loads(preset_path(name).read_text())


@dataclass(frozen=True)
class PaperModel:
    """One model of the paper's pipeline: what it does there, and the stage and backend that run it
    here (``backend`` None: no backend yet, ``instead`` says what the preset uses)."""

    model: str
    role: str
    stage: str
    backend: str | None
    instead: str = ""


PAPER_MODELS = (
    PaperModel("Gemini (a VLM)", "describes the action and object; picks I_c and I_p around each state change",
               "keyframes.verifier", "vlm"),
    PaperModel("100DOH hand-object detector", "per-frame hand boxes and contact states", "keyframes", None,
               "the hands' own motion and contact from the sidecar's or the bundled estimator's joints"),
    PaperModel("Metric3D v2", "metric depth of I_p", "depth", "metric3d"),
    PaperModel("GroundingDINO + SAM2", "the object in I_c by the hand-box prior, projected to I_p", "mask",
               "grounded-sam2"),
    PaperModel("HaMeR", "the hand mesh (MANO) at I_c", "hand", "hamer"),
    PaperModel("SpaTracker", "points of I_p followed to I_c", "track", "spatracker"),
    PaperModel("GMM", "the contact point among the tracked points under the fingers", "contact", "gmm"),
)
