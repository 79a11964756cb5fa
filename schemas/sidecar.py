"""The optional sidecar ``NAME.json`` beside a clip (conventions: "Input"). Every key is optional."""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator

# records keep intrinsics and joints as float32: a finite float64 beyond this would be stored as
# inf (found by fuzzing, tests/human2afford/test_fuzz.py: 1e308 passed here and failed downstream)
FLOAT32_LIMIT = 3.4e38


def _storable(values: list[float]) -> bool:
    """Every value finite and within float32 (map, not a generator: a clip's ~6,000 joint values)."""
    return all(map(math.isfinite, values)) and max(map(abs, values), default=0.0) < FLOAT32_LIMIT


class Intrinsics(BaseModel):
    model_config = ConfigDict(extra="ignore")
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float

    @field_validator("fx", "fy", "cx", "cy")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not _storable([v]):
            raise ValueError(f"must be finite and under {FLOAT32_LIMIT:g} in magnitude")
        return v


class SidecarHand(BaseModel):
    model_config = ConfigDict(extra="ignore")
    frame: int = Field(ge=0)
    side: str
    joints_cam: list[list[float]]
    joints_uv: list[list[float]]

    @field_validator("side")
    @classmethod
    def _side(cls, v: str) -> str:
        if v not in ("left", "right"):
            raise ValueError("side must be 'left' or 'right'")
        return v

    @field_validator("joints_cam")
    @classmethod
    def _cam(cls, v: list[list[float]]) -> list[list[float]]:
        return _joints(v, 3)

    @field_validator("joints_uv")
    @classmethod
    def _uv(cls, v: list[list[float]]) -> list[list[float]]:
        return _joints(v, 2)


def _joints(rows: list[list[float]], dim: int) -> list[list[float]]:
    if len(rows) != 21 or any(len(r) != dim for r in rows):
        raise ValueError(f"expected 21 joints of {dim} values, got {len(rows)} rows")
    if not _storable([x for r in rows for x in r]):
        raise ValueError(f"joints contain NaN or inf (or a value over {FLOAT32_LIMIT:g}, which float32 cannot hold)")
    return rows


class Sidecar(BaseModel):
    model_config = ConfigDict(extra="ignore")
    intrinsics: Intrinsics | None = None
    instruction: str | None = None
    action: str | None = None
    object: str | None = None
    depth: str | None = None
    # frames per second of a folder of numbered frames (else ingest.frames_fps); a video's or a
    # recording's own timing wins over it
    fps: float | None = Field(None, gt=0, le=10_000)  # NaN and inf fail the bounds
    hands: list[SidecarHand] = Field(default_factory=list)
