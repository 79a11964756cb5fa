"""depth-anything: a real DepthAnythingForDepthEstimation (tiny config, random weights) from a local
directory, in-process and through its actor pool; the requirements check; the focal rescaling."""
import numpy as np
import pytest
import torch

from human2afford.config import ConfigError, load_config
from human2afford.dag import STAGES
from human2afford.media import decode_depth, decode_rgb
from stages.depth import DepthStage
from stages.depth_models import IMAGENET_MEAN, IMAGENET_STD, model_input
from stages.models import check_backends
from tests.stages.chain import CLIPS, make_stage, run_stage
from tests.tiny_models import depth_anything_dir, real_weights

STAGE = "depth"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return depth_anything_dir(tmp_path_factory.mktemp("depth_anything") / "Tiny-Metric")


def _direct_depth(model_dir, rgb_png, size):
    """The model run by hand on one frame, resized to the frame: what the backend must give."""
    from transformers import DepthAnythingForDepthEstimation
    import cv2

    model = DepthAnythingForDepthEstimation.from_pretrained(model_dir).eval()
    rgb = decode_rgb(rgb_png)
    x = model_input(rgb, size, np.asarray(IMAGENET_MEAN, np.float32), np.asarray(IMAGENET_STD, np.float32))
    with torch.inference_mode():
        d = model(pixel_values=torch.from_numpy(x)[None]).predicted_depth[0].numpy()
    return cv2.resize(d, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)


def test_model_input_keeps_aspect_in_patch_multiples():
    x = model_input(np.zeros((180, 240, 3), np.uint8), 70, np.zeros(3, np.float32), np.ones(3, np.float32))
    assert x.shape == (3, 70, 98) and x.dtype == np.float32


def test_depth_anything_gives_the_models_metric_depth(chain, model_dir):
    events = chain.input_of(STAGE)
    result = run_stage(DepthStage, chain.context, events, backend="depth-anything", model_dir=str(model_dir),
                       input_size=70)
    assert result.rejects == [] and len(result.outputs) == CLIPS
    for out, ev in zip(result.outputs, events):
        assert out.depth_source == "depth-anything:Tiny-Metric" and out.event_id == ev.event_id
        for png, rgb in ((out.depth_p, ev.rgb_p), (out.depth_c, ev.rgb_c)):
            got = decode_depth(png)
            assert got.shape == (ev.height, ev.width)
            want = _direct_depth(model_dir, rgb, 70)
            assert np.abs(got - want).max() <= 0.0005 + 1e-4  # millimetre PNG rounding
            assert 0 < got.min() and got.max() <= 20.0  # the metric head: sigmoid x max_depth


def test_reference_focal_rescales_the_depth(chain, model_dir):
    ev = chain.input_of(STAGE)[0]
    plain = run_stage(DepthStage, chain.context, [ev], backend="depth-anything", model_dir=str(model_dir), input_size=70)
    ref = ev.fx / ev.width / 2  # the training camera had half this clip's focal: everything twice as far
    scaled = run_stage(DepthStage, chain.context, [ev], backend="depth-anything", model_dir=str(model_dir),
                       input_size=70, reference_fx_over_width=ref)
    a, b = decode_depth(plain.outputs[0].depth_p), decode_depth(scaled.outputs[0].depth_p)
    assert np.abs(b - 2 * a).max() <= 0.0015


def test_records_of_several_clips_run_as_one_model_batch(chain, model_dir):
    stage = make_stage(DepthStage, chain.context, backend="depth-anything", model_dir=str(model_dir), input_size=70)
    (backend,) = stage.backends
    batches = []
    backend.infer = lambda items: batches.append(len(items)) or backend.local_infer(items)
    result = stage.process_batch(chain.input_of(STAGE))
    assert len(result.outputs) == CLIPS and batches == [2 * CLIPS]  # I_p and I_c of every clip, one call


def test_missing_weights_are_named_before_any_work(tmp_path, model_dir):
    cfg = load_config(None, ["depth.backend=depth-anything", f"depth.model_dir={tmp_path / 'nowhere'}"])
    with pytest.raises(ConfigError, match=r"depth backend 'depth-anything'.*nowhere does not exist \(depth.model_dir\)"):
        check_backends(cfg, STAGES)
    with pytest.raises(ConfigError, match="set depth.model_dir"):
        check_backends(load_config(None, ["depth.backend=depth-anything"]), STAGES)
    relative = depth_anything_dir(tmp_path / "relative", depth_estimation_type="relative")
    with pytest.raises(ConfigError, match="relative depth model; depth-anything needs a metric one"):
        check_backends(load_config(None, ["depth.backend=depth-anything", f"depth.model_dir={relative}"]), STAGES)
    check_backends(load_config(None, ["depth.backend=depth-anything", f"depth.model_dir={model_dir}"]), STAGES)


def test_auto_never_picks_a_model_backend(chain):
    out = run_stage(DepthStage, chain.context, chain.input_of(STAGE)).outputs
    assert {o.depth_source for o in out} == {"sidecar"}


@pytest.mark.gpu
def test_real_depth_anything_v2_metric(chain):
    model_dir = real_weights("H2A_DEPTH_ANYTHING_DIR", "Depth-Anything-V2-Metric")
    result = run_stage(DepthStage, chain.context, chain.input_of(STAGE), backend="depth-anything",
                       model_dir=str(model_dir))
    assert result.rejects == []
    for out in result.outputs:
        d = decode_depth(out.depth_p)
        assert 0.1 < np.median(d[d > 0]) < 5.0  # a table-top scene is within reach, not at the far plane


# --- metric3d ------------------------------------------------------------------------------------
# The network is a stand-in (tests/tiny_models.py: Metric3D's interface and ONNX names, two small
# convolutions, weights chosen by the test); what is tested is everything around it: the real
# onnxruntime and torch.hub paths, the layout in the canonical input, and the focal rescaling.
from human2afford.media import encode_rgb  # noqa: E402
from stages.depth_models import CanonicalLayout  # noqa: E402
from tests.stages.chain import mutate  # noqa: E402
from tests.tiny_models import metric3d_hub, metric3d_onnx  # noqa: E402


@pytest.fixture(scope="module")
def m3d_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("metric3d")


def _m3d_cfg(**m3d):
    from human2afford.config import Metric3dConfig
    return Metric3dConfig(**m3d)


def _run(chain, records, **m3d):
    return run_stage(DepthStage, chain.context, records, backend="metric3d", metric3d=_m3d_cfg(**m3d))


def test_the_canonical_layout_of_a_240x180_frame():
    layout = CanonicalLayout.of(180, 240, (616, 1064))
    # 616 / 180 = 3.4222 < 1064 / 240: the height fills the input; 240 x 3.4222 = 821.3 -> 821 columns
    assert layout.scale == pytest.approx(616 / 180) and layout.size == (616, 821)
    assert layout.pad == (0, 0, 121, 122)  # 243 columns of padding, split as Metric3D does


def test_onnx_constant_depth_comes_back_rescaled_by_the_resized_focal(chain, m3d_dir):
    onnx = metric3d_onnx(m3d_dir / "const" / "metric3d_vit_small.onnx", "constant", constant=2.0)
    ev = mutate(chain.input_of(STAGE)[0], fx=300.0, fy=300.0)  # a 240x180 frame
    (out,) = _run(chain, [ev], onnx=str(onnx)).outputs
    # by hand: fx' = 300 x 616 / 180 = 1026.67 px in the network input; 2.0 m x 1026.67 / 1000 = 2.0533 m
    for png in (out.depth_p, out.depth_c):
        d = decode_depth(png)
        assert d.shape == (180, 240) and np.abs(d - 2.0533).max() <= 0.0006  # millimetre PNG
    assert out.depth_source == "metric3d-v2-vit-small"


def test_onnx_depth_lands_on_the_pixels_it_was_computed_from(chain, m3d_dir):
    onnx = metric3d_onnx(m3d_dir / "red" / "metric3d_vit_small.onnx", "red")
    img = np.zeros((180, 240, 3), np.uint8)
    img[:, 150:, 0] = 255  # red from column 150 on
    ev = mutate(chain.input_of(STAGE)[0], fx=300.0, fy=300.0, rgb_p=encode_rgb(img))
    d = decode_depth(_run(chain, [ev], onnx=str(onnx)).outputs[0].depth_p)
    scale = 300 * 616 / 180 / 1000
    red = 1.0 + (255 - 123.675) / 58.395  # black normalises below 0: depth 1; red above: 1 + its value
    assert np.abs(d[:, :148] - 1.0 * scale).max() <= 0.0006
    assert np.abs(d[:, 152:] - red * scale).max() <= 0.0006
    assert d[90, 149] < d[90, 150]  # the edge where the frame has it: the padding was taken off


def test_hub_clone_and_checkpoint_give_what_the_onnx_export_gives(chain, m3d_dir):
    repo, ckpt = metric3d_hub(m3d_dir / "hub", "random")
    onnx = metric3d_onnx(m3d_dir / "random" / "metric3d_vit_small.onnx", "random")
    events = chain.input_of(STAGE)
    hub = _run(chain, events, repo_dir=str(repo), checkpoint=str(ckpt))
    ort = _run(chain, events, onnx=str(onnx))
    assert hub.rejects == [] and len(hub.outputs) == CLIPS
    for a, b, ev in zip(hub.outputs, ort.outputs, events):
        assert a.depth_source == b.depth_source == "metric3d-v2-vit-small" and a.event_id == ev.event_id
        da, db = decode_depth(a.depth_p), decode_depth(b.depth_p)
        assert da.shape == (ev.height, ev.width) and (da > 0).all()
        assert np.abs(da - db).max() <= 0.0011  # normalised outside (hub) or inside (the export): the same


def test_the_hub_model_runs_with_the_checkpoints_weights(chain, m3d_dir):
    repo, ckpt = metric3d_hub(m3d_dir / "hub_const", "constant", constant=3.0)
    ev = mutate(chain.input_of(STAGE)[0], fx=300.0, fy=300.0)
    d = decode_depth(_run(chain, [ev], repo_dir=str(repo), checkpoint=str(ckpt)).outputs[0].depth_p)
    assert np.abs(d - 3.0 * 300 * 616 / 180 / 1000).max() <= 0.0006  # not the entry point's random init


def test_metric3d_records_of_several_clips_run_as_one_batch(chain, m3d_dir):
    onnx = metric3d_onnx(m3d_dir / "batch" / "metric3d_vit_small.onnx", "random")
    stage = make_stage(DepthStage, chain.context, backend="metric3d", metric3d=_m3d_cfg(onnx=str(onnx)))
    (backend,) = [b for b in stage.backends if b.name == "metric3d"]
    batches = []
    backend.infer = lambda items: batches.append(len(items)) or backend.local_infer(items)
    assert len(stage.process_batch(chain.input_of(STAGE)).outputs) == CLIPS and batches == [2 * CLIPS]


def test_metric3d_requirements_name_what_is_missing(tmp_path, m3d_dir):
    def problems(*sets):
        with pytest.raises(ConfigError) as e:
            check_backends(load_config(None, ["depth.backend=metric3d", *sets]), STAGES)
        return str(e.value)

    assert "Metric3D: set depth.metric3d.onnx (its ONNX export) or depth.metric3d.repo_dir and depth.metric3d.checkpoint" in problems()
    assert "Metric3D checkpoint: set depth.metric3d.checkpoint" in problems(f"depth.metric3d.repo_dir={tmp_path}")
    assert f"{tmp_path / 'hubconf.py'} is missing (depth.metric3d.repo_dir)" in problems(f"depth.metric3d.repo_dir={tmp_path}")
    assert f"{tmp_path / 'x.onnx'} does not exist (depth.metric3d.onnx)" in problems(f"depth.metric3d.onnx={tmp_path / 'x.onnx'}")
    repo, ckpt = metric3d_hub(tmp_path / "deps", dependencies=("torch", "no_such_package_h2a"))
    hub = [f"depth.metric3d.repo_dir={repo}", f"depth.metric3d.checkpoint={ckpt}"]
    assert "python package 'no_such_package_h2a' is not installed" in problems(*hub)
    assert "has no entry point 'metric3d_vit_large'" in problems(*hub, "depth.metric3d.model=metric3d_vit_large")
    good, ckpt = metric3d_hub(tmp_path / "good")
    check_backends(load_config(None, ["depth.backend=metric3d", f"depth.metric3d.repo_dir={good}",
                                      f"depth.metric3d.checkpoint={ckpt}"]), STAGES)


def test_a_checkpoint_of_another_model_fails_at_load(chain, m3d_dir, tmp_path):
    repo, _ = metric3d_hub(m3d_dir / "hub_other")
    other = tmp_path / "other.pth"
    torch.save({"model_state_dict": {"encoder.weight": torch.zeros(2)}}, other)
    stage = make_stage(DepthStage, chain.context, backend="metric3d",
                       metric3d=_m3d_cfg(repo_dir=str(repo), checkpoint=str(other)))
    with pytest.raises(ValueError, match="holds none of metric3d_vit_small's parameters"):
        stage.backends[0].load("cpu")


@pytest.mark.gpu
def test_real_metric3d_v2(chain):
    import os

    onnx = os.environ.get("H2A_METRIC3D_ONNX")
    m3d = {"onnx": onnx} if onnx else {"repo_dir": str(real_weights("H2A_METRIC3D_REPO", "Metric3D clone")),
                                       "checkpoint": str(real_weights("H2A_METRIC3D_CKPT", "Metric3D v2 (.pth)"))}
    result = _run(chain, chain.input_of(STAGE), **m3d)
    assert result.rejects == []
    for out in result.outputs:
        d = decode_depth(out.depth_p)
        assert 0.1 < np.median(d[d > 0]) < 5.0  # a table-top scene is within reach
