"""Tiny real models for the adapter tests: each real model class built from its own config with
random weights (no weights can be downloaded), saved the way a user's local directory would be."""
from __future__ import annotations

import os
import warnings

import numpy as np
from pathlib import Path

import pytest


def depth_anything_dir(path: Path, depth_estimation_type: str = "metric") -> Path:
    """A DepthAnythingForDepthEstimation (DINOv2 backbone, 4 layers of width 32; ~0.14 M
    parameters, random weights) saved with save_pretrained into ``path``."""
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    torch.manual_seed(0)
    backbone = Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                            patch_size=14, image_size=70, out_features=["stage1", "stage2", "stage3", "stage4"],
                            reshape_hidden_states=False)
    config = DepthAnythingConfig(backbone_config=backbone, neck_hidden_sizes=[8, 16, 32, 32], fusion_hidden_size=16,
                                 head_hidden_size=8, reassemble_hidden_size=32,
                                 depth_estimation_type=depth_estimation_type, max_depth=20)
    DepthAnythingForDepthEstimation(config).eval().save_pretrained(path)
    return path


def real_weights(env: str, what: str) -> Path:
    """The directory of real weights named by the environment variable ``env``; the test skips,
    saying so, when it is not set or does not exist."""
    value = os.environ.get(env)
    if not value or not Path(value).expanduser().exists():
        pytest.skip(f"real {what} weights absent: set {env} to their local path")
    return Path(value).expanduser()


DETECTOR_VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "object", "cup", "mug", "bottle", "box",
                  "handle", "drawer", "door", "the", "of", "block", "can", "bowl"]


def grounding_dino_dir(path: Path) -> Path:
    """A GroundingDinoForObjectDetection (Swin of width 16 + a 1-layer BERT of width 32, 20
    queries; ~0.4 M parameters, random weights) with a real BertTokenizer over a small vocabulary."""
    import torch
    from transformers import BertConfig, BertTokenizer, GroundingDinoConfig, GroundingDinoForObjectDetection, SwinConfig

    torch.manual_seed(0)
    backbone = SwinConfig(embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=7, image_size=224,
                          out_features=["stage2", "stage3", "stage4"])
    text = BertConfig(vocab_size=len(DETECTOR_VOCAB), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=64, max_position_embeddings=64)
    config = GroundingDinoConfig(backbone_config=backbone, text_config=text, d_model=32, encoder_layers=1,
                                 decoder_layers=2, encoder_ffn_dim=64, decoder_ffn_dim=64, encoder_attention_heads=2,
                                 decoder_attention_heads=2, num_queries=20, num_feature_levels=4, encoder_n_points=2,
                                 decoder_n_points=2, max_text_len=32)
    path.mkdir(parents=True, exist_ok=True)
    GroundingDinoForObjectDetection(config).eval().save_pretrained(path)
    (path / "vocab.txt").write_text("\n".join(DETECTOR_VOCAB) + "\n")
    BertTokenizer(str(path / "vocab.txt")).save_pretrained(path)
    return path


def sam2_dir(path: Path, size: int = 256) -> Path:
    """A Sam2Model (Hiera of width 16, 5 blocks, at ``size`` x ``size``; ~0.35 M parameters,
    random weights)."""
    import torch
    from transformers import (Sam2Config, Sam2HieraDetConfig, Sam2MaskDecoderConfig, Sam2Model,
                              Sam2PromptEncoderConfig, Sam2VisionConfig)

    torch.manual_seed(0)
    # the global-attention block must not open a stage (Hiera pools queries there)
    backbone = Sam2HieraDetConfig(hidden_size=16, num_attention_heads=1, image_size=[size, size],
                                  blocks_per_stage=[1, 1, 2, 1], embed_dim_per_stage=[16, 32, 64, 128],
                                  num_attention_heads_per_stage=[1, 1, 1, 1], window_size_per_stage=[8, 4, 4, 4],
                                  global_attention_blocks=[3], window_positional_embedding_background_size=[4, 4])
    vision = Sam2VisionConfig(backbone_config=backbone, backbone_channel_list=[128, 64, 32, 16],
                              backbone_feature_sizes=[[size // 4] * 2, [size // 8] * 2, [size // 16] * 2],
                              fpn_hidden_size=32)
    config = Sam2Config(vision_config=vision,
                        prompt_encoder_config=Sam2PromptEncoderConfig(hidden_size=32, image_size=size, patch_size=16),
                        mask_decoder_config=Sam2MaskDecoderConfig(hidden_size=32, num_hidden_layers=2,
                                                                  num_attention_heads=2, mlp_dim=64,
                                                                  iou_head_hidden_dim=32))
    Sam2Model(config).eval().save_pretrained(path)
    return path


def mano_pickle(path: Path, seed: int = 0) -> Path:
    """A structural MANO_RIGHT.pkl: the keys and shapes smplx reads (778 vertices, 16 joints, the
    real kinematic tree), random values; a real mesh's rest shape around a hand-sized box."""
    import pickle

    rng = np.random.default_rng(seed)
    v, j = 778, 16
    parents = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]  # MANO: 5 chains of 3 from the root
    regressor = rng.random((j, v))
    data = {
        "v_template": rng.uniform(-0.05, 0.05, (v, 3)),
        "f": rng.integers(0, v, (1538, 3)).astype(np.int64),
        "shapedirs": rng.normal(0, 1e-3, (v, 3, 10)),
        "posedirs": rng.normal(0, 1e-4, (v, 3, 135)),
        "J_regressor": regressor / regressor.sum(axis=1, keepdims=True),
        "kintree_table": np.array([[2**32 - 1 if p < 0 else p for p in parents], list(range(j))], np.int64),
        "weights": rng.dirichlet(np.ones(j), v),
        "hands_components": rng.normal(0, 1, (45, 45)),
        "hands_mean": rng.normal(0, 0.1, 45),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(data))
    return path


# --- Metric3D: a stand-in network with Metric3D's interface (not its architecture or weights) ---
METRIC3D_STANDIN = '''
class StandInMetric3D(torch.nn.Module):
    """A stand-in for Metric3D's network: its interface (``inference({'input': x}) -> (pred_depth,
    confidence, output_dict)``, x (B, 3, H, W) normalised, pred_depth (B, 1, H, W) canonical-camera
    depth), two small convolutions for a body; the weights decide what it computes."""

    def __init__(self):
        super().__init__()
        self.body = torch.nn.Conv2d(3, 4, 3, padding=1)
        self.head = torch.nn.Conv2d(4, 1, 1)

    def inference(self, data):
        x = data["input"]
        depth = torch.relu(self.head(torch.relu(self.body(x)))) + 0.1
        return depth, torch.ones_like(depth), {"prediction": depth}
'''


def metric3d_standin(weights: str = "random", constant: float = 2.0, seed: int = 0):
    """The stand-in with ``weights``: ``random``; ``constant`` (depth ``constant`` everywhere);
    ``red`` (depth 1 + max(0, the normalised red channel) at each pixel)."""
    import torch

    scope = {"torch": torch}
    exec(METRIC3D_STANDIN, scope)  # noqa: S102 -- the class is written into the hub dir's hubconf.py as well
    torch.manual_seed(seed)
    model = scope["StandInMetric3D"]().eval()
    with torch.no_grad():
        if weights == "constant":
            model.head.weight.zero_()
            model.head.bias.fill_(constant - 0.1)
        elif weights == "red":
            model.body.weight.zero_()
            model.body.bias.zero_()
            model.body.weight[0, 0, 1, 1] = 1.0  # the centre tap of red: the pixel itself
            model.head.weight.zero_()
            model.head.weight[0, 0] = 1.0
            model.head.bias.fill_(0.9)
    return model


def metric3d_onnx(path: Path, weights: str = "random", input_hw: tuple[int, int] = (616, 1064), **kw) -> Path:
    """The stand-in exported as the repo's onnx/metric3d_onnx_export.py exports Metric3D: input
    ``image`` (1, 3, H, W) RGB 0-255, the ImageNet normalisation inside, output ``pred_depth``
    (1, 1, H, W), static shapes."""
    import torch

    class Export(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net
            self.register_buffer("mean", torch.tensor([123.675, 116.28, 103.53]).view(1, 3, 1, 1))
            self.register_buffer("std", torch.tensor([58.395, 57.12, 57.375]).view(1, 3, 1, 1))

        def forward(self, image):
            return self.net.inference({"input": (image - self.mean) / self.std})[0]

    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # the TorchScript exporter (dynamo=False: no onnxscript needed) is deprecated
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(Export(metric3d_standin(weights, **kw)), (torch.zeros(1, 3, *input_hw),), str(path),
                          input_names=["image"], output_names=["pred_depth"], opset_version=17, dynamo=False)
    return path


def metric3d_hub(path: Path, weights: str = "random", dependencies: tuple[str, ...] = ("torch",), **kw) -> tuple[Path, Path]:
    """A local hub directory (hubconf.py whose ``metric3d_vit_small`` entry returns the stand-in
    with fresh random weights, as Metric3D's does with ``pretrain=False``) and a checkpoint
    ``{'model_state_dict': ...}`` of the stand-in with ``weights``: (repo_dir, checkpoint)."""
    import torch

    repo = path / "Metric3D"
    repo.mkdir(parents=True, exist_ok=True)
    (repo / "hubconf.py").write_text(
        f"dependencies = {list(dependencies)!r}\n\nimport torch\n{METRIC3D_STANDIN}\n\n"
        "def metric3d_vit_small(pretrain=False, **kwargs):\n    return StandInMetric3D()\n")
    ckpt = path / "metric_depth_vit_small_800k.pth"
    torch.save({"model_state_dict": metric3d_standin(weights, **kw).state_dict()}, ckpt)
    return repo, ckpt


# --- CoTracker3: a stand-in predictor with CoTracker's interface (not its architecture or weights) -
COTRACKER_STANDIN = '''
class StandInCoTrackerNet(torch.nn.Module):
    """The stand-in's weights (what a checkpoint holds): a velocity (2,) pixels per frame, and a
    1x1 convolution giving each pixel's visibility logit from its colour (0-1)."""

    def __init__(self):
        super().__init__()
        self.velocity = torch.nn.Parameter(torch.randn(2))
        self.vis = torch.nn.Conv2d(3, 1, 1)

    def forward(self, video, queries):
        """video (B, T, 3, H, W) 0-255, queries (B, N, 3) (t, x, y) -> tracks (B, T, N, 2): each
        point moves by ``velocity`` per frame from its query frame; visibility (B, T, N) in 0-1:
        the sigmoid of the logit of the pixel under the point."""
        b, t, _, h, w = video.shape
        frames = torch.arange(t, device=video.device, dtype=torch.float32).view(1, t, 1, 1)
        tracks = queries[:, None, :, 1:] + (frames - queries[:, None, :, :1]) * self.velocity
        logits = self.vis(video.flatten(0, 1) / 255.0).view(b, t, h * w)
        u = tracks[..., 0].round().long().clamp(0, w - 1)
        v = tracks[..., 1].round().long().clamp(0, h - 1)
        return tracks, torch.sigmoid(torch.gather(logits, 2, v * w + u))


class StandInCoTrackerPredictor(torch.nn.Module):
    """CoTracker's predictor interface. Offline: ``forward(video, queries=q) -> (tracks,
    visibility > 0.9)``. Online (``online=True``, ``step`` = 8): ``forward(video_chunk,
    is_first_step=True, queries=q)`` first, then chunks of 2 x step frames every step frames, each
    answer covering every frame seen so far (visibility > 0.6). ``max_frames`` records the most
    frames one call handed the network."""

    def __init__(self, online=False):
        super().__init__()
        self.model = StandInCoTrackerNet()
        self.online = online
        self.step = 8
        self.max_frames = 0

    def forward(self, video=None, queries=None, video_chunk=None, is_first_step=False, **kwargs):
        if not self.online:
            self.max_frames = max(self.max_frames, video.shape[1])
            tracks, vis = self.model(video, queries)
            return tracks, vis > 0.9
        if is_first_step:
            self.queries, self.frames = queries, {}
            self.calls = 0
            return None, None
        start = self.calls * self.step
        self.calls += 1
        for i in range(video_chunk.shape[1]):
            self.frames[start + i] = video_chunk[:, i]
        self.max_frames = max(self.max_frames, video_chunk.shape[1])
        seen = torch.stack([self.frames[f] for f in range(len(self.frames))], dim=1)
        tracks, vis = self.model(seen, self.queries)
        return tracks, vis > 0.6
'''


COTRACKER_VIS_BIAS = 6.0


def cotracker_standin(weights: str = "random", velocity=(1.0, 0.5), seed: int = 0, online: bool = False):
    """The stand-in predictor with ``weights``: ``random``, or ``moving`` (every point moves by
    ``velocity`` per frame; visible where the pixel under it is brighter than (COTRACKER_VIS_BIAS + ln 9) / 20 on average)."""
    import torch

    scope = {"torch": torch}
    exec(COTRACKER_STANDIN, scope)  # noqa: S102 -- the classes are written into the hub dir's hubconf.py as well
    torch.manual_seed(seed)
    predictor = scope["StandInCoTrackerPredictor"](online=online).eval()
    if weights == "moving":
        with torch.no_grad():
            predictor.model.velocity.copy_(torch.tensor(velocity))
            predictor.model.vis.weight.fill_(20.0 / 3)
            predictor.model.vis.bias.fill_(-COTRACKER_VIS_BIAS)  # sigmoid > 0.9 where the mean colour > (bias + ln 9) / 20
    return predictor


def cotracker_hub(path: Path, weights: str = "random", online: bool = False, **kw) -> tuple[Path, Path]:
    """A local hub directory (hubconf.py with ``cotracker3_offline`` and ``cotracker3_online``
    entries returning the stand-in predictor with fresh random weights, as CoTracker's do with
    ``pretrained=False``) and a checkpoint of the stand-in's ``.model`` with ``weights``."""
    import torch

    repo = path / "co-tracker"
    repo.mkdir(parents=True, exist_ok=True)
    (repo / "hubconf.py").write_text(
        f"import torch\n{COTRACKER_STANDIN}\n\n"
        "def cotracker3_offline(*, pretrained=True, **kwargs):\n    return StandInCoTrackerPredictor(online=False)\n\n\n"
        "def cotracker3_online(*, pretrained=True, **kwargs):\n    return StandInCoTrackerPredictor(online=True)\n")
    ckpt = path / ("scaled_online.pth" if online else "scaled_offline.pth")
    torch.save(cotracker_standin(weights, online=online, **kw).model.state_dict(), ckpt)
    return repo, ckpt
