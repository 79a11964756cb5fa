"""cotracker3: the track backend on a test-made local hub clone whose entry points return a stand-in
predictor (tests/tiny_models.py: CoTracker's call interface and checkpoint layout, a velocity and a
1x1 convolution for weights; not CoTracker's network). What is tested is everything around it: the
torch.hub path and checkpoint, the windows and the re-queried points between them, the online
feeding, the visibility as track_occluded, the batch across clips."""
import numpy as np
import pytest

from human2afford.config import ConfigError, CoTrackerConfig, load_config
from human2afford.dag import STAGES
from stages.common import read_rgb_frames
from stages.models import check_backends
from stages.track import TrackStage
from stages.track_models import requery
from tests.stages.chain import CLIPS, make_stage, run_stage
from tests.tiny_models import COTRACKER_VIS_BIAS, cotracker_hub, real_weights

STAGE = "track"
VELOCITY = np.array([1.0, 0.5], np.float32)


@pytest.fixture(scope="module")
def hub(tmp_path_factory):
    root = tmp_path_factory.mktemp("cotracker")
    repo, moving = cotracker_hub(root / "moving", "moving", velocity=tuple(VELOCITY))
    _, online = cotracker_hub(root / "online", "moving", velocity=tuple(VELOCITY), online=True)
    _, random = cotracker_hub(root / "random", "random")
    return {"repo": repo, "moving": moving, "online": online, "random": random}


def _stage(chain, hub, ckpt="moving", **co):
    return make_stage(TrackStage, chain.context, backend="cotracker3",
                      cotracker=CoTrackerConfig(repo_dir=str(hub["repo"]), checkpoint=str(hub[ckpt]), **co))


def _visible_by_hand(chain, record, points):
    """The moving stand-in's visibility at I_c, worked out from the frame: a point is visible
    where the mean colour m (0-1) under it exceeds (bias + ln 9) / 20 (sigmoid(20 m - bias) > 0.9)."""
    frame = read_rgb_frames(chain.context, record, [record.contact_frame])[record.contact_frame]
    h, w = frame.shape[:2]
    u = np.clip(np.rint(points[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(points[:, 1]).astype(int), 0, h - 1)
    return frame[v, u].mean(axis=1) / 255.0 > (COTRACKER_VIS_BIAS + np.log(9)) / 20


def test_requery_takes_the_last_frame_a_point_was_seen_in_the_overlap():
    visible = np.array([[[1, 1, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]]], bool)  # (B=1, T=4, N=3)
    assert requery(np.zeros((1, 4, 3, 2)), visible, 1, 4).tolist() == [[3, 2, 1]]  # unseen: the window's start


def test_windows_chain_the_points_from_ip_to_ic(chain, hub):
    records = chain.input_of(STAGE)
    spans = [r.contact_frame - r.pre_contact_frame for r in records]
    assert max(spans) > 12  # several windows of 6 frames below
    stage = _stage(chain, hub, window_frames=6, window_overlap=2)
    result = stage.process_batch(records)
    assert result.rejects == [] and len(result.outputs) == CLIPS
    assert stage.backends[0].predictor.max_frames <= 6  # the model never held more than a window
    for out, rec, span in zip(result.outputs, records, spans):
        start = np.asarray(out.track_points_p, np.float32).reshape(-1, 2)
        end = np.asarray(out.track_points_c, np.float32).reshape(-1, 2)
        assert out.track_source == "cotracker3:cotracker3_offline" and len(start) > 8
        # re-queried at the right frames, every window adds its frames' motion and nothing else
        assert np.abs(end - (start + span * VELOCITY)).max() < 1e-3
        assert out.track_occluded == (~_visible_by_hand(chain, rec, end)).tolist()
    occluded = [p for o in result.outputs for p in o.track_occluded]
    assert 0 < sum(occluded) < len(occluded)  # some points seen at I_c and some not: the visibility is used
    whole = run_stage(TrackStage, chain.context, records, backend="cotracker3",
                      cotracker=CoTrackerConfig(repo_dir=str(hub["repo"]), checkpoint=str(hub["moving"])))
    for a, b in zip(whole.outputs, result.outputs):  # one window or several: the same tracks
        assert np.abs(np.subtract(a.track_points_c, b.track_points_c)).max() < 1e-3 and a.track_occluded == b.track_occluded


def test_the_online_model_is_fed_its_chunks(chain, hub):
    stage = _stage(chain, hub, ckpt="online", model="cotracker3_online")
    result = stage.process_batch(chain.input_of(STAGE))
    assert result.rejects == [] and len(result.outputs) == CLIPS
    assert stage.backends[0].predictor.max_frames <= 16  # chunks of 2 x step
    for out in result.outputs:
        start = np.asarray(out.track_points_p, np.float32).reshape(-1, 2)
        span = out.contact_frame - out.pre_contact_frame
        assert out.track_source == "cotracker3:cotracker3_online"
        assert np.abs(np.asarray(out.track_points_c).reshape(-1, 2) - (start + span * VELOCITY)).max() < 1e-3


def test_random_weights_give_track_records_like_lk(chain, hub):
    records = chain.input_of(STAGE)
    lk = run_stage(TrackStage, chain.context, records, backend="lk").outputs
    stage = _stage(chain, hub, ckpt="random")
    (backend,) = [b for b in stage.backends if b.name == "cotracker3"]
    batches = []
    backend.infer = lambda items: batches.append(len(items)) or backend.local_infer(items)
    co = stage.process_batch(records).outputs
    assert batches == [CLIPS]  # one model call for every clip
    for a, b in zip(lk, co):
        assert b.track_points_p == a.track_points_p  # the same points sampled in I_p
        assert len(b.track_points_c) == len(a.track_points_c) and len(b.track_occluded) == len(a.track_occluded)
        assert np.isfinite(b.track_points_c).all() and b.event_id == a.event_id


def test_cotracker_requirements_name_what_is_missing(tmp_path, hub):
    def problems(*sets):
        with pytest.raises(ConfigError) as e:
            check_backends(load_config(None, ["track.backend=cotracker3", *sets]), STAGES)
        return str(e.value)

    assert "set track.cotracker.repo_dir" in problems() and "set track.cotracker.checkpoint" in problems()
    repo = [f"track.cotracker.repo_dir={hub['repo']}", f"track.cotracker.checkpoint={hub['moving']}"]
    assert "has no entry point 'cotracker2'" in problems(*repo, "track.cotracker.model=cotracker2")
    assert "window_overlap (8) must be below window_frames (8)" in problems(*repo, "track.cotracker.window_frames=8")
    check_backends(load_config(None, ["track.backend=cotracker3", *repo]), STAGES)


@pytest.mark.gpu
def test_real_cotracker3(chain):
    repo = real_weights("H2A_COTRACKER_REPO", "CoTracker clone")
    ckpt = real_weights("H2A_COTRACKER3_CKPT", "CoTracker3 (scaled_offline.pth)")
    result = run_stage(TrackStage, chain.context, chain.input_of(STAGE), backend="cotracker3",
                       cotracker=CoTrackerConfig(repo_dir=str(repo), checkpoint=str(ckpt)))
    assert result.rejects == [] and len(result.outputs) == CLIPS
