"""Controlled errors for the oracle stand-ins (the error budget): each stand-in answers from the
truth, then spoils its answer as told here. Every error is seeded by what is asked, so a run is
repeatable and a resumed one gives the same answers."""
from __future__ import annotations

import hashlib

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class OracleErrors(BaseModel):
    """What each stand-in gets wrong (all zero: the truth)."""

    model_config = ConfigDict(extra="forbid")

    depth_scale: float = Field(1.0, gt=0, description="Metric3D: depth multiplied by this (a wrong metric scale)")
    depth_noise: float = Field(0.0, ge=0, description="Metric3D: per-pixel multiplicative Gaussian noise, this std (0.02: 2 %)")
    mask_px: int = Field(0, description="SAM2: the mask's boundary moved by this many pixels (negative: eroded, positive: dilated)")
    box_px: float = Field(0.0, ge=0, description="GroundingDINO: each box side moved by up to this many pixels")
    track_drift_px: float = Field(0.0, ge=0, description="CoTracker: each track drifts by this many pixels per frame, in a direction of its own")
    track_noise_px: float = Field(0.0, ge=0, description="CoTracker: Gaussian noise of this std on every tracked position")
    vlm_wrong: float = Field(0.0, ge=0, le=1, description="VLM: this fraction of its answers pick the wrong contact frame")
    vlm_wrong_frames: int = Field(4, description="VLM: a wrong answer's contact frame is this many frames from the true one (later when positive)")
    seed: int = 0


def rng_for(errors: OracleErrors, *key) -> np.random.Generator:
    """A generator seeded by the errors' seed and ``key`` (what was asked)."""
    digest = hashlib.sha256(repr((errors.seed, *key)).encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def moved_boundary(mask: np.ndarray, px: int) -> np.ndarray:
    """(H, W) bool ``mask`` eroded (px < 0) or dilated (px > 0) by ``|px|`` pixels (a disc)."""
    if px == 0 or not mask.any():
        return mask
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(px) + 1, 2 * abs(px) + 1))
    op = cv2.dilate if px > 0 else cv2.erode
    return op(mask.astype(np.uint8), disc).astype(bool)
