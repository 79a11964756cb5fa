"""Training on a tiny real dataset: the loss falls, a stopped run resumes onto the same loss curve,
and the CLI trains, evaluates and predicts."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from human2afford.cli import main
from human2afford.loader import AffordanceDataset, LoaderError
from human2afford.train.evaluate import _collate
from human2afford.train.model import RoboPCA, rope_2d
from human2afford.train.text import make_text_encoder
from human2afford.train.trainer import TrainConfig, Trainer, to_model_inputs

TINY = dict(image_size=(48, 36), dim=32, heads=2, layers=1, enc_channels=16, text_encoder="hashed-bow",
            batch_size=4, diffusion_steps=20, split_train=1.0, split_val=0.0, warmup_steps=0)


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _fixed_loss(trainer: Trainer, batch: dict) -> float:
    """The objective on one batch with fixed diffusion steps and noise (a fair before/after)."""
    trainer.model.eval()
    gen = torch.Generator().manual_seed(123)
    with torch.no_grad():
        cond = trainer.model.condition(*to_model_inputs(batch, trainer.text))
        return float(np.mean([float(trainer.diffusion.loss(trainer.model, cond, batch["contact_uv"], batch["rot6d"],
                                                           gen)["loss"]) for _ in range(8)]))


def test_a_few_steps_lower_the_loss(serial_run, tmp_path):
    out, _ = serial_run
    cfg = TrainConfig(data=[str(out)], steps=200, lr=2e-3, ckpt_every=1000, **TINY)
    trainer = Trainer(cfg, tmp_path / "run", progress=False)
    ds = AffordanceDataset(trainer.refs, cfg.resize())
    batch = _collate([ds[i] for i in range(len(ds))])
    before = _fixed_loss(trainer, batch)
    assert len(trainer.fit()) == 200
    assert _fixed_loss(trainer, batch) < 0.85 * before


def test_stopped_run_resumes_onto_the_same_loss_curve(serial_run, tmp_path):
    out, _ = serial_run
    cfg = TrainConfig(data=[str(out)], steps=6, ckpt_every=2, **TINY)
    whole = Trainer(cfg, tmp_path / "a", progress=False).fit()
    # stopped after step 3 (as a kill would): the checkpoint is at step 2, step 3 is logged
    Trainer(cfg, tmp_path / "b", progress=False).fit(stop_after=3)
    resumed = Trainer(cfg, tmp_path / "b", progress=False)
    assert resumed.step == 2
    again = resumed.fit()
    assert [r["step"] for r in again] == list(range(1, 7))
    assert [r["loss"] for r in again] == [r["loss"] for r in whole]
    lines = (tmp_path / "b" / "losses.jsonl").read_text().splitlines()
    assert [json.loads(line)["loss"] for line in lines] == [r["loss"] for r in whole]
    with pytest.raises(LoaderError, match="other settings"):
        Trainer(cfg.model_copy(update={"lr": 1e-2}), tmp_path / "b", progress=False)


def test_rope_attention_depends_on_relative_positions_only():
    torch.manual_seed(0)
    q, k = torch.randn(1, 1, 3, 8), torch.randn(1, 1, 3, 8)
    pos = torch.tensor([[[0.0, 0.0], [5.0, 2.0], [9.0, 7.0]]])
    shifted = pos + torch.tensor([3.0, -4.0])
    a = rope_2d(q, pos) @ rope_2d(k, pos).transpose(-1, -2)
    b = rope_2d(q, shifted) @ rope_2d(k, shifted).transpose(-1, -2)
    assert torch.allclose(a, b, atol=1e-5)


def test_model_shapes_and_the_dformer_slot():
    model = RoboPCA(64, (48, 36), dim=32, heads=2, layers=1, enc_channels=16)
    b = 2
    cond = model.condition(torch.rand(b, 3, 36, 48), torch.rand(b, 1, 36, 48), torch.ones(b, 1, 36, 48),
                           torch.rand(b, 5, 64), torch.zeros(b, 5, dtype=torch.bool))
    assert cond["tokens"].shape == (b, 6 * 5, 32) and cond["pos"].shape == (b, 30, 2)  # 48x36 / 8, rounded up
    loc, rot = model.denoise(cond, torch.randn(b, 8), torch.tensor([0, 5]))
    assert loc.shape == (b, 2) and rot.shape == (b, 6)
    with pytest.raises(RuntimeError, match="dformerv2"):
        RoboPCA(64, rgbd_encoder="dformerv2")


def test_minilm_text_encoder_works_offline():
    enc = make_text_encoder("minilm")
    a, b = enc.tokens("pick up the mug by its handle"), enc.tokens("open the drawer")
    assert a.shape[1] == 384 and a.shape[0] > b.shape[0] >= 3
    tokens, pad = enc.batch(["open the drawer", "pick up the mug by its handle"])
    assert tokens.shape == (2, a.shape[0], 384) and bool(pad[0, -1]) and not bool(pad[1].any())


def test_cli_train_evaluate_predict(serial_run, synth_clips, tmp_path, capsys):
    out, _ = serial_run
    run = tmp_path / "run"
    sets = [f"--set={k}={json.dumps(v)}" for k, v in TINY.items() if k not in ("batch_size",)]
    assert main(["train", "--data", str(out), "--steps", "3", "--out", str(run), "--batch-size", "2",
                 "--no-progress", *sets]) == 0
    assert (run / "loss_curve.png").exists() and (run / "checkpoint.pt").exists()
    assert main(["train", "--data", str(out), "--steps", "3", "--out", str(run), "--batch-size", "2",
                 "--no-progress", *sets]) == 0  # finished run: nothing to do
    report_path = tmp_path / "eval.json"
    assert main(["evaluate", "--data", str(out), "--ckpt", str(run), "--split", "train", "--videos",
                 str(synth_clips), "--json", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["samples"] >= 3
    for block in (report["model"], report["baselines"]["image_centre"], report["baselines"]["mask_centroid"]):
        assert set(block) >= {"sr", "nss", "dtm", "rot_err_deg_median"}
        assert 0 <= block["sr"] <= 1 and 0 <= block["dtm"] <= 1
    assert any(g.startswith("functional_part=") for g in report["groups"])
    # against the truth too: the curated labels of these clean clips sit on it (a few px, a degree)
    truth = report["truth"]
    assert truth["samples"] == report["samples"] and set(truth) >= {"model", "image_centre", "curated_label"}
    assert truth["curated_label"]["sr"] == 1.0 and truth["curated_label"]["rot_err_deg_median"] < 3.0
    assert truth["image_centre"]["rot_err_deg_median"] > truth["curated_label"]["rot_err_deg_median"]
    assert main(["evaluate", "--data", str(out), "--ckpt", str(run), "--split", "test", "--where",
                 "source = 'nobody'"]) == 2

    import pyarrow.parquet as pq
    row = pq.read_table(sorted((out / "dataset").glob("*.parquet"))[0]).slice(0, 1).to_pylist()[0]
    for name in ("rgb", "depth", "mask"):
        (tmp_path / f"{name}.png").write_bytes(row[name])
    capsys.readouterr()
    assert main(["predict", "--ckpt", str(run), "--image", str(tmp_path / "rgb.png"), "--depth",
                 str(tmp_path / "depth.png"), "--mask", str(tmp_path / "mask.png"), "--instruction",
                 row["instruction"], "--intrinsics", f"{row['fx']},{row['fy']},{row['cx']},{row['cy']}"]) == 0
    pred = json.loads(capsys.readouterr().out)
    u, v = pred["contact_uv"]
    assert 0 <= u < row["width"] and 0 <= v < row["height"]
    z = cv2.imread(str(tmp_path / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert len(pred["pose"]) == 7 and pred["contact_xyz"][2] > 0.1
    x = (u - row["cx"]) * pred["contact_xyz"][2] / row["fx"]
    assert abs(pred["contact_xyz"][0] - x) < 1e-3 and z.dtype == np.uint16
    r = np.array(pred["rotation"])
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-4)


def test_sigkilled_cli_run_resumes_onto_the_same_loss_curve(serial_run, tmp_path):
    """A real ``h2a train`` process killed with SIGKILL mid-run, then the same command again."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out, _ = serial_run
    sets = [f"--set={k}={json.dumps(v)}" for k, v in TINY.items() if k != "batch_size"]

    def cmd(run_dir):
        return [sys.executable, "-m", "human2afford.cli", "train", "--data", str(out), "--steps", "40",
                "--out", str(run_dir), "--batch-size", "2", "--ckpt-every", "4", "--no-progress", *sets]

    subprocess.run(cmd(tmp_path / "whole"), check=True, capture_output=True, timeout=300)
    whole = (tmp_path / "whole" / "losses.jsonl").read_text().splitlines()
    log = tmp_path / "killed" / "losses.jsonl"
    proc = subprocess.Popen(cmd(tmp_path / "killed"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if log.exists() and len(log.read_text().splitlines()) >= 6:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = len(log.read_text().splitlines())
    assert killed_at < 40, "the run finished before it could be killed"
    subprocess.run(cmd(tmp_path / "killed"), check=True, capture_output=True, timeout=300)
    assert log.read_text().splitlines() == whole


def test_cli_bad_input_is_a_one_line_usage_error(tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "nothing"), "--steps", "1", "--out", str(tmp_path / "r")]) == 2
    assert main(["evaluate", "--ckpt", str(tmp_path / "no_run")]) == 2
    assert main(["train", "--data", str(tmp_path), "--steps", "1", "--out", str(tmp_path / "r"),
                 "--set", "layers=-"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("h2a: error:") for line in err)
    assert "no dataset shards" in err[0] and "no checkpoint" in err[1]
