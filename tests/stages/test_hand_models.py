"""hamer: what it needs is named before any work; its crop camera lands in the clip's camera; the
pose stage takes a mesh's palm normal as it takes the joints'."""
import numpy as np
import pytest

from human2afford.config import ConfigError, load_config
from human2afford.dag import STAGES
from stages.hand_models import camera_translation
from stages.models import check_backends
from stages.pose import PoseStage
from tests.stages.chain import mutate, run_stage
from tests.tiny_models import real_weights


def test_hamer_names_what_is_missing(tmp_path):
    cfg = load_config(None, ["hand.backend=hamer", f"hand.mano_dir={tmp_path}"])
    with pytest.raises(ConfigError) as e:
        check_backends(cfg, STAGES)
    msg = str(e.value)
    assert "hand backend 'hamer': python package 'hamer' is not installed" in msg
    assert "HaMeR checkpoint: set hand.hamer_checkpoint" in msg
    assert f"MANO model: {tmp_path / 'MANO_RIGHT.pkl'} is missing (hand.mano_dir)" in msg


def _hamer_tree(root):
    """HaMeR's layout: <clone>/_DATA/hamer_ckpts/checkpoints/hamer.ckpt, its model_config.yaml two
    levels up, and the data its code reads from ./_DATA."""
    ckpt = root / "_DATA" / "hamer_ckpts" / "checkpoints" / "hamer.ckpt"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"ckpt")
    return ckpt


def test_hamer_names_its_data_files_and_finds_its_directory(tmp_path):
    from human2afford.config import HandConfig
    from stages.hand_models import HamerHand, hamer_root

    ckpt = _hamer_tree(tmp_path / "hamer")
    (tmp_path / "mano").mkdir()
    (tmp_path / "mano" / "MANO_RIGHT.pkl").write_bytes(b"x")
    cfg = HandConfig(backend="hamer", hamer_checkpoint=str(ckpt), mano_dir=str(tmp_path / "mano"))
    assert hamer_root(cfg) == (tmp_path / "hamer").resolve()
    problems = HamerHand(cfg, None).requirements()
    assert f"HaMeR model config: {ckpt.parent.parent / 'model_config.yaml'} is missing (it comes with the checkpoint)" in problems
    data = (tmp_path / "hamer").resolve() / "_DATA" / "data"
    assert f"HaMeR data: {data / 'mano' / 'MANO_RIGHT.pkl'} is missing (hand.hamer_dir)" in problems
    assert f"HaMeR data: {data / 'mano_mean_params.npz'} is missing (hand.hamer_dir)" in problems
    elsewhere = tmp_path / "ckpt_alone" / "hamer.ckpt"
    elsewhere.parent.mkdir()
    elsewhere.write_bytes(b"ckpt")
    assert hamer_root(HandConfig(hamer_checkpoint=str(elsewhere))) is None
    assert any("set hand.hamer_dir" in p for p in HamerHand(HandConfig(hamer_checkpoint=str(elsewhere)), None).requirements())


def test_hamer_loads_in_its_own_directory(tmp_path, monkeypatch):
    """HaMeR's loader reads ./_DATA: the backend runs it from the directory holding _DATA, and goes
    back. A stand-in ``hamer`` package records where it was called from (HaMeR itself cannot be
    installed here)."""
    import os
    import sys

    from human2afford.config import HandConfig
    from stages.hand_models import HamerHand

    ckpt = _hamer_tree(tmp_path / "clone")
    pkg = tmp_path / "site" / "hamer"
    (pkg / "models").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "models" / "__init__.py").write_text(
        "import os, torch\nCALLS = []\n"
        "def load_hamer(checkpoint):\n"
        "    assert os.path.isdir('./_DATA'), os.getcwd()\n"
        "    CALLS.append((os.getcwd(), checkpoint))\n"
        "    return torch.nn.Linear(1, 1), {'MODEL': {}}\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    for name in [m for m in sys.modules if m == "hamer" or m.startswith("hamer.")]:
        monkeypatch.delitem(sys.modules, name)
    here = os.getcwd()
    backend = HamerHand(HandConfig(backend="hamer", hamer_checkpoint=str(ckpt)), None)
    backend.load("cpu")
    from hamer.models import CALLS

    assert CALLS == [(str((tmp_path / "clone").resolve()), str(ckpt.resolve()))] and os.getcwd() == here


def test_wilor_names_what_is_missing(tmp_path):
    (tmp_path / "wilor" / "models").mkdir(parents=True)
    (tmp_path / "wilor" / "models" / "__init__.py").write_text("")
    cfg = load_config(None, ["hand.backend=wilor", f"hand.wilor_dir={tmp_path}"])
    with pytest.raises(ConfigError) as e:
        check_backends(cfg, STAGES)
    msg = str(e.value)
    assert "python package 'pytorch_lightning' is not installed (pip install pytorch-lightning)" in msg
    assert f"WiLoR clone: {tmp_path / 'pretrained_models' / 'wilor_final.ckpt'} is missing (hand.wilor_dir)" in msg
    assert f"{tmp_path / 'mano_data' / 'MANO_RIGHT.pkl'} is missing" in msg
    assert "wilor/models/__init__.py" not in msg  # what is there is not reported
    with pytest.raises(ConfigError, match="WiLoR clone: set hand.wilor_dir"):
        check_backends(load_config(None, ["hand.backend=wilor"]), STAGES)


def test_crop_camera_to_clip_camera_recovers_the_hand():
    fx, cx, cy, box = 600.0, 320.0, 240.0, 120.0
    hand = np.array([0.08, -0.05, 0.6])
    u, v = fx * hand[0] / hand[2] + cx, fx * hand[1] / hand[2] + cy  # the crop is centred on the hand
    s = 2 * fx / (hand[2] * box)  # weak perspective: the crop's scale at that depth
    assert np.allclose(camera_translation(np.array([s, 0, 0]), np.array([u, v]), box, (640, 480), fx, cx, cy), hand)


def test_pose_uses_the_meshs_palm_normal(chain):
    rec = chain.input_of("pose")[0]
    joints = np.asarray(rec.joints_cam_c).reshape(21, 3)
    plain = run_stage(PoseStage, chain.context, [rec]).outputs[0]
    n = np.asarray(plain.palm_normal_cam)
    tilted = n + 0.3 * np.cross(n, joints[8] - joints[4]) / np.linalg.norm(joints[8] - joints[4])
    tilted /= np.linalg.norm(tilted)
    out = run_stage(PoseStage, chain.context, [mutate(rec, palm_normal_cam_c=tilted.tolist())]).outputs[0]
    assert np.allclose(out.palm_normal_cam, tilted, atol=1e-6)
    assert not np.allclose(out.quat_wxyz, plain.quat_wxyz, atol=1e-3)


@pytest.mark.gpu
def test_real_wilor(chain):
    clone = real_weights("H2A_WILOR_DIR", "WiLoR (a clone with pretrained_models/ and mano_data/)")
    from stages.hand import HandStage

    result = run_stage(HandStage, chain.context, chain.input_of("hand"), backend="wilor", wilor_dir=str(clone))
    assert result.outputs and all(o.palm_normal_cam_c for o in result.outputs)
    assert {o.hand_source for o in result.outputs} == {"wilor"}


@pytest.mark.gpu
def test_real_hamer(chain):
    ckpt = real_weights("H2A_HAMER_CHECKPOINT", "HaMeR")
    mano = real_weights("H2A_MANO_DIR", "MANO (MANO_RIGHT.pkl)")
    from stages.hand import HandStage

    result = run_stage(HandStage, chain.context, chain.input_of("hand"), backend="hamer",
                       hamer_checkpoint=str(ckpt), mano_dir=str(mano))
    assert result.outputs and all(o.palm_normal_cam_c for o in result.outputs)
