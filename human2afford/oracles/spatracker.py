"""SpaTracker's oracle stand-in, loaded as the real one is: a local "clone" holding
``models/spatracker/predictor.py`` with ``SpaTrackerPredictor(checkpoint, interp_shape,
seq_length)``, whose ``forward(video, video_depth=..., queries=..., wind_length=...)`` answers
(tracks (1, T, N, 3): x, y and depth; visibility (1, T, N); the query frames) from the truth, as
the CoTracker3 stand-in does. The backend's depth per frame, call and read-out are under test.
"""
from __future__ import annotations

import json
from pathlib import Path

PREDICTOR = '''"""Oracle stand-in for SpaTracker (written by human2afford.oracles): answers true tracks."""
from pathlib import Path

import torch

from human2afford.oracles.cotracker import oracle_predictor


class SpaTrackerPredictor(torch.nn.Module):
    def __init__(self, checkpoint="", interp_shape=(384, 512), seq_length=16):
        super().__init__()
        state = torch.load(checkpoint, map_location="cpu", weights_only=False)
        assert "oracle" in state, f"{checkpoint} is not the oracle's checkpoint"
        self.oracle = oracle_predictor(Path(__file__).parents[2] / "oracle.json")
        self.interp_shape = interp_shape

    @torch.no_grad()
    def forward(self, video, video_depth=None, queries=None, segm_mask=None, grid_size=0, grid_query_frame=0,
                backward_tracking=False, depth_predictor=None, wind_length=8):
        assert video_depth is not None and video_depth.shape[0] == video.shape[1], "a depth per frame"
        tracks, visible = self.oracle(video, queries=queries)
        t = torch.arange(video.shape[1])[:, None].expand(-1, tracks.shape[2])
        depth = video_depth[t, 0, tracks[0, ..., 1].round().long().clamp(0, video.shape[3] - 1),
                            tracks[0, ..., 0].round().long().clamp(0, video.shape[4] - 1)]
        return torch.cat([tracks, depth[None, ..., None]], dim=-1), visible, queries[..., 0].to(torch.uint8)
'''


def write_clone(path: Path, truth_dir: Path, errors: dict) -> tuple[Path, Path]:
    """(repo_dir, checkpoint) of a SpaTracker stand-in answering from the clips in ``truth_dir``."""
    import torch

    package = path / "models" / "spatracker"
    package.mkdir(parents=True, exist_ok=True)
    for init in (path / "models" / "__init__.py", package / "__init__.py"):
        init.write_text("")
    (package / "predictor.py").write_text(PREDICTOR)
    (path / "oracle.json").write_text(json.dumps({"truth": str(truth_dir), "errors": errors}))
    checkpoint = path / "spaT_oracle.pth"
    torch.save({"oracle": torch.zeros(1)}, checkpoint)
    return path, checkpoint
