"""Records of every stage, each declared once as a pydantic model; Arrow schemas are derived."""
from schemas.arrow import Record, arrow_schema
from schemas.records import (
    FINGER_PAIRS,
    ClipRecord,
    ClipRef,
    ContactRecord,
    DepthRecord,
    HandAnnotation,
    HandRecord,
    KeyframeRecord,
    MaskRecord,
    PoseRecord,
    RejectRecord,
    TrackRecord,
    TrainingSample,
)

__all__ = [
    "FINGER_PAIRS", "ClipRecord", "ClipRef", "ContactRecord", "DepthRecord", "HandAnnotation", "HandRecord",
    "KeyframeRecord", "MaskRecord", "PoseRecord", "Record", "RejectRecord", "TrackRecord",
    "TrainingSample", "arrow_schema",
]
