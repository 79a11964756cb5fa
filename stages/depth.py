"""Metric depth of I_p and I_c. ``sidecar``: the clip's sensor depth; ``none``: no depth for this
sample (``depth_source = "none"``, the depth columns null), which the later stages handle with
their depth-free paths (metric-depth models such as Metric3D v2 or Depth Anything register here as
further backends, before ``none``)."""
from __future__ import annotations

from human2afford.config import DepthConfig
from human2afford.media import encode_depth
from schemas import DepthRecord, KeyframeRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import read_depth_frames
from stages.depth_models import DepthAnythingDepth, Metric3dDepth

REGISTRY = Registry("depth")


@REGISTRY.register("sidecar")
class SidecarDepth(Backend):
    def unsupported(self, record: KeyframeRecord) -> str | None:
        return None if record.depth_uri else "needs sidecar depth (no metric-depth model configured)"

    def process(self, record: KeyframeRecord) -> list[DepthRecord]:
        p, c = record.pre_contact_frame, record.contact_frame
        depth = read_depth_frames(self.context, record, [p, c])
        if not (depth[p] > 0).any():
            raise Reject(f"sidecar depth of frame {p} is empty (all unknown)")
        return [DepthRecord.extend(record, depth_p=encode_depth(depth[p]),
                            depth_c=encode_depth(depth[c]), depth_source=self.name)]


@REGISTRY.register("none")
class NoDepth(Backend):
    """The offline default has no monocular metric-depth model, and says so rather than guessing."""

    def process(self, record: KeyframeRecord) -> list[DepthRecord]:
        return [DepthRecord.extend(record, depth_p=None, depth_c=None, depth_source=self.name)]


class DepthStage(Stage):
    name = "depth"
    config_model = DepthConfig
    input_model = KeyframeRecord
    output_model = DepthRecord
    registry = REGISTRY

# model backends (after the offline ones: ``auto`` never reaches them; name them in the config)
REGISTRY.register("depth-anything")(DepthAnythingDepth)
REGISTRY.register("metric3d")(Metric3dDepth)
