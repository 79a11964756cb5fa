"""Ingest: validate a listed file as a clip (decodable video, sane sidecar, confined depth path).

Everything that can be wrong with an input file is found here and becomes a reject row, so later
stages see only clips they can read.
"""
from __future__ import annotations

import json
import posixpath

from pydantic import ValidationError

from human2afford.config import IngestConfig, digest
from human2afford.media import MediaError, depth_info, probe_video
from human2afford.storage import confined_join
from schemas import ClipRecord, ClipRef, HandAnnotation
from schemas.sidecar import Sidecar
from stages.base import Backend, Registry, Reject, Stage

VIDEO_EXTENSIONS = (".mp4", ".mov", ".mkv", ".webm", ".avi")
CLIP_EXTENSIONS = VIDEO_EXTENSIONS + (".mcap",)

REGISTRY = Registry("ingest")


def clip_id_for(ref: ClipRef) -> str:
    """Deterministic: the clip's path relative to the input root and its size."""
    rel = posixpath.relpath(ref.clip_uri, ref.input_root) if ref.clip_uri.startswith(ref.input_root) else ref.clip_uri
    return digest({"rel": rel, "size": ref.size})


def _validation_reason(e: ValidationError) -> str:
    err = e.errors()[0]
    where = ".".join(str(p) for p in err["loc"])
    return f"{where}: {err['msg']}"


@REGISTRY.register("video")
class VideoIngest(Backend):
    """A video file with an optional JSON sidecar."""

    def unsupported(self, record: ClipRef) -> str | None:
        return None if record.clip_uri.lower().endswith(VIDEO_EXTENSIONS) else "not a video file extension"

    def process(self, ref: ClipRef) -> list[ClipRecord]:
        storage = self.context.storage
        if ref.listing_issue:
            raise Reject(ref.listing_issue)
        if ref.size == 0:
            raise Reject("empty file (0 bytes)")
        try:
            with storage.open_input(ref.clip_uri) as f:
                info = probe_video(f)
        except MediaError as e:
            raise Reject(f"unreadable video: {e}") from None
        if info.num_frames < self.config.min_frames:
            raise Reject(f"video has {info.num_frames} frame(s); at least {self.config.min_frames} needed")
        if info.num_frames > self.config.max_frames:
            raise Reject(f"video has {info.num_frames} frames; at most {self.config.max_frames} allowed")
        sidecar_uri = posixpath.splitext(ref.clip_uri)[0] + ".json"
        sidecar = self._read_sidecar(sidecar_uri) if storage.exists(sidecar_uri) else Sidecar()
        depth_uri = self._depth_uri(ref, sidecar, info) if sidecar.depth else None
        hands = self._hands(sidecar, info.num_frames)
        k = sidecar.intrinsics
        return [ClipRecord(
            clip_id=clip_id_for(ref), clip_uri=ref.clip_uri, num_frames=info.num_frames,
            width=info.width, height=info.height, fps=info.fps,
            fx=k.fx if k else None, fy=k.fy if k else None, cx=k.cx if k else None, cy=k.cy if k else None,
            instruction=sidecar.instruction or _default_instruction(sidecar),
            action=sidecar.action, object_category=sidecar.object, depth_uri=depth_uri, hands=hands,
        )]

    def _read_sidecar(self, uri: str) -> Sidecar:
        name = posixpath.basename(uri)
        if self.context.storage.size(uri) > self.config.max_sidecar_bytes:
            raise Reject(f"sidecar {name} is larger than {self.config.max_sidecar_bytes} bytes; refused")
        raw = self.context.storage.read_bytes(uri)
        try:
            data = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise Reject(f"sidecar {name} is not valid JSON ({type(e).__name__}: {str(e)[:80]})") from None
        if not isinstance(data, dict):
            raise Reject(f"sidecar {name} must hold a JSON object, not {type(data).__name__}")
        try:
            return Sidecar.model_validate(data)
        except ValidationError as e:
            raise Reject(f"sidecar {name}: {_validation_reason(e)}") from None

    def _depth_uri(self, ref: ClipRef, sidecar: Sidecar, info) -> str:
        uri = confined_join(ref.input_root, posixpath.dirname(ref.clip_uri), sidecar.depth)
        if uri is None:
            raise Reject("sidecar depth path leaves the input root; refused (never read)")
        if not self.context.storage.exists(uri):
            raise Reject(f"sidecar depth file {posixpath.basename(uri)} not found")
        try:
            with self.context.storage.open_input(uri) as f:
                d = depth_info(f)
        except MediaError as e:
            raise Reject(f"sidecar depth: {e}") from None
        if d.num_frames != info.num_frames:
            raise Reject(f"sidecar depth has {d.num_frames} frames but the video has {info.num_frames}")
        if (d.width, d.height) != (info.width, info.height):
            raise Reject(f"sidecar depth is {d.width}x{d.height} but the video is {info.width}x{info.height}")
        return uri

    @staticmethod
    def _hands(sidecar: Sidecar, num_frames: int) -> list[HandAnnotation]:
        hands = []
        for h in sidecar.hands:
            if h.frame >= num_frames:
                raise Reject(f"sidecar hands: frame {h.frame} is past the video's {num_frames} frames")
            hands.append(HandAnnotation(
                frame=h.frame, side=h.side,
                joints_cam=[x for row in h.joints_cam for x in row],
                joints_uv=[x for row in h.joints_uv for x in row]))
        return sorted(hands, key=lambda a: (a.frame, a.side))


@REGISTRY.register("mcap")
class McapIngest(Backend):
    """MCAP recordings are listed as clips; their decoder is a later addition, so they are rejected
    with that reason rather than silently skipped."""

    def unsupported(self, record: ClipRef) -> str | None:
        return None if record.clip_uri.lower().endswith(".mcap") else "not an .mcap file"

    def process(self, ref: ClipRef) -> list[ClipRecord]:
        raise Reject("MCAP ingest is not available in this version (video clips only)")


def _default_instruction(sidecar: Sidecar) -> str:
    if sidecar.action and sidecar.object:
        return f"{sidecar.action} the {sidecar.object}"
    return ""


class IngestStage(Stage):
    name = "ingest"
    config_model = IngestConfig
    input_model = ClipRef
    output_model = ClipRecord
    registry = REGISTRY

