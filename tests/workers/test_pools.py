"""Actor pools: a real model backend (tiny Depth Anything, random weights) served by Ray actors on
CPU: one load per actor, batches across clips, back-pressure, broken weights failing at start."""
import numpy as np
import pytest

from human2afford.config import load_config
from human2afford.dag import STAGES, stage_keys
from human2afford.media import decode_depth
from stages.depth import DepthStage
from tests.stages.chain import CLIPS, make_stage
from tests.tiny_models import depth_anything_dir
from workers.pools import attach, start_pools


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return depth_anything_dir(tmp_path_factory.mktemp("pool_model") / "Tiny-Metric")


def _cfg(model_dir, *extra):
    return load_config(None, ["depth.backend=depth-anything", f"depth.model_dir={model_dir}", "depth.input_size=70",
                              *extra])


def _stage(chain, cfg):
    section = dict(cfg.depth)  # shallow: nested sections stay models (model_copy does not validate)
    stage = make_stage(DepthStage, chain.context, **section)
    stage.context.chain_key = stage_keys(cfg)["depth"]
    return stage


def test_pool_serves_the_model_in_batches_across_clips(ray_session, chain, model_dir):
    cfg = _cfg(model_dir, "run.pools.depth.actors=2", "run.pools.depth.batch_size=4")
    events = chain.input_of("depth")
    local = _stage(chain, cfg).process_batch(events).outputs
    pools = start_pools(cfg, stage_keys(cfg), STAGES)
    try:
        stage = attach(_stage(chain, cfg))
        assert stage.backends[0].infer is not None  # found the pool
        result = stage.process_batch(events)
        stats = pools.stats()["depth/depth-anything"]
    finally:
        pools.close()
    assert result.rejects == [] and len(result.outputs) == CLIPS
    for a, b in zip(local, result.outputs):
        assert b.depth_source == "depth-anything:Tiny-Metric"
        assert np.abs(decode_depth(a.depth_p) - decode_depth(b.depth_p)).max() <= 0.0011
    assert len(stats) == 2 and len({s["pid"] for s in stats}) == 2  # two actors, two processes
    assert sum(s["items"] for s in stats) == 2 * CLIPS  # I_p and I_c of every clip
    assert sum(s["calls"] for s in stats) == 2  # 6 items in batches of 4: two calls
    assert {s["device"] for s in stats} == {"cpu"}  # the CPU fallback: no GPU here


def test_full_queues_make_the_caller_wait_not_fail(ray_session, chain, model_dir):
    cfg = _cfg(model_dir, "run.pools.depth.batch_size=1", "run.pools.depth.max_pending_calls=1",
               "run.pools.depth.max_in_flight=3")
    pools = start_pools(cfg, stage_keys(cfg), STAGES)
    try:
        result = attach(_stage(chain, cfg)).process_batch(chain.input_of("depth"))
        (stats,) = pools.stats()["depth/depth-anything"]
    finally:
        pools.close()
    assert len(result.outputs) == CLIPS and stats["calls"] == 2 * CLIPS


def test_a_broken_checkpoint_fails_the_pool_at_start(ray_session, tmp_path, chain):
    broken = depth_anything_dir(tmp_path / "broken")
    (broken / "model.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(Exception, match="(?i)safetensor|header|deserializ"):
        start_pools(_cfg(broken), stage_keys(_cfg(broken)), STAGES)


def test_without_a_pool_the_backend_runs_in_process(ray_session, chain, model_dir):
    stage = attach(_stage(chain, _cfg(model_dir)))
    assert stage.backends[0].infer is None
    assert len(stage.process_batch(chain.input_of("depth")[:1]).outputs) == 1


def test_h2a_run_on_ray_uses_the_pool(ray_session, chain, model_dir, tmp_path):
    import pyarrow.parquet as pq
    from human2afford.pipeline import run_pipeline

    cfg = load_config(None, ["depth.backend=depth-anything", f"depth.model_dir={model_dir}", "depth.input_size=70"],
                      executor="ray", shard_size=2)
    report = run_pipeline(cfg, str(chain.root), str(tmp_path / "out"))
    assert report["stages"]["depth"]["out"] == CLIPS and report["stages"]["depth"]["rejected"] == 0
    rows = pq.read_table(tmp_path / "out" / "stages" / "depth").to_pylist()
    assert len(rows) == CLIPS and {r["depth_source"] for r in rows} == {"depth-anything:Tiny-Metric"}
    assert not [a for a in ray_session.util.list_named_actors() if str(a).startswith("h2a-pool")]  # closed


def test_a_gpu_pool_on_a_cluster_without_gpus_is_a_config_error(ray_session, model_dir):
    from human2afford.config import ConfigError

    cfg = _cfg(model_dir, "run.pools.depth.num_gpus=0.5")
    with pytest.raises(ConfigError, match=r"depth pool wants num_gpus=0.5 per actor but the Ray cluster has 0 GPU"):
        start_pools(cfg, stage_keys(cfg), STAGES)


def test_metric3d_onnx_through_its_pool(ray_session, chain, tmp_path):
    """The metric3d backend (ONNX stand-in network, tests/tiny_models.py) served by an actor."""
    from tests.tiny_models import metric3d_onnx

    onnx = metric3d_onnx(tmp_path / "metric3d_vit_small.onnx", "random")
    cfg = load_config(None, ["depth.backend=metric3d", f"depth.metric3d.onnx={onnx}", "run.pools.depth.batch_size=4"])
    events = chain.input_of("depth")
    local = _stage(chain, cfg).process_batch(events).outputs
    pools = start_pools(cfg, stage_keys(cfg), STAGES)
    try:
        result = attach(_stage(chain, cfg)).process_batch(events)
        (stats,) = pools.stats()["depth/metric3d"]
    finally:
        pools.close()
    assert len(result.outputs) == CLIPS and stats["items"] == 2 * CLIPS and stats["calls"] == 2
    for a, b in zip(local, result.outputs):
        assert b.depth_source == "metric3d-v2-vit-small"
        assert np.array_equal(decode_depth(a.depth_p), decode_depth(b.depth_p))


def test_cotracker3_through_its_pool(ray_session, chain, tmp_path):
    """The cotracker3 backend (a stand-in predictor on a test-made hub clone, tests/tiny_models.py)
    served by an actor: one batch for the clips, the records those of the in-process run."""
    from stages.track import TrackStage
    from tests.tiny_models import cotracker_hub

    repo, ckpt = cotracker_hub(tmp_path, "random")
    cfg = load_config(None, ["track.backend=cotracker3", f"track.cotracker.repo_dir={repo}",
                             f"track.cotracker.checkpoint={ckpt}", "run.pools.track.batch_size=8"])

    def stage():
        s = make_stage(TrackStage, chain.context, **dict(cfg.track))
        s.context.chain_key = stage_keys(cfg)["track"]
        return s

    records = chain.input_of("track")
    local = stage().process_batch(records).outputs
    pools = start_pools(cfg, stage_keys(cfg), STAGES)
    try:
        result = attach(stage()).process_batch(records)
        (stats,) = pools.stats()["track/cotracker3"]
    finally:
        pools.close()
    assert stats["calls"] == 1 and stats["items"] == CLIPS
    assert [o.track_points_c for o in result.outputs] == [o.track_points_c for o in local]
    assert [o.track_occluded for o in result.outputs] == [o.track_occluded for o in local]
