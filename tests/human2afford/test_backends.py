"""h2a backends: every registered backend and verifier, usable or with what is missing."""
import json

from human2afford.cli import main
from human2afford.dag import DROID_STAGES, STAGES
from stages.keyframes import VERIFIERS
from tests.tiny_models import depth_anything_dir


def _rows(capsys, *sets):
    assert main(["backends", "--json", *[a for s in sets for a in ("--set", s)]]) == 0
    return {(r["stage"], r["backend"]): r for r in json.loads(capsys.readouterr().out)}


def test_every_backend_is_listed_with_what_it_lacks(capsys, tmp_path):
    rows = _rows(capsys)
    for stage in STAGES + DROID_STAGES:
        for name in stage.registry.names():
            assert (stage.name, name) in rows
    assert {b for s, b in rows if s == "keyframes.verifier"} == set(VERIFIERS)
    assert rows[("depth", "sidecar")]["usable"] and rows[("depth", "sidecar")]["kind"] == "offline"
    assert rows[("depth", "depth-anything")]["missing"] == ["Depth Anything weights: set depth.model_dir"]
    assert "HaMeR checkpoint: set hand.hamer_checkpoint" in rows[("hand", "hamer")]["missing"]
    assert rows[("keyframes.verifier", "vlm")]["usable"] is False
    assert rows[("depth", "metric3d")]["missing"] == [
        "Metric3D: set depth.metric3d.onnx (its ONNX export) or depth.metric3d.repo_dir and depth.metric3d.checkpoint "
        "(a clone of github.com/YvanYin/Metric3D and its .pth)"]
    assert "set track.cotracker.checkpoint" in "; ".join(rows[("track", "cotracker3")]["missing"])
    for key in (("depth", "metric3d"), ("track", "cotracker3"), ("hand", "hamer"), ("keyframes.verifier", "vlm")):
        assert rows[key]["needs"]  # what to supply and where it comes from
    assert rows[("track", "lk")]["needs"] == ""


def test_new_model_backends_become_usable_when_configured(capsys, tmp_path):
    from tests.tiny_models import cotracker_hub, metric3d_onnx

    onnx = metric3d_onnx(tmp_path / "metric3d_vit_small.onnx")
    repo, ckpt = cotracker_hub(tmp_path / "co")
    rows = _rows(capsys, "depth.backend=metric3d", f"depth.metric3d.onnx={onnx}", "track.backend=cotracker3",
                 f"track.cotracker.repo_dir={repo}", f"track.cotracker.checkpoint={ckpt}")
    for key in (("depth", "metric3d"), ("track", "cotracker3")):
        assert rows[key]["usable"] and rows[key]["selected"] and rows[key]["missing"] == []


def test_a_configured_model_directory_makes_its_backend_usable(capsys, tmp_path):
    model = depth_anything_dir(tmp_path / "da")
    rows = _rows(capsys, "depth.backend=depth-anything", f"depth.model_dir={model}")
    assert rows[("depth", "depth-anything")]["usable"] and rows[("depth", "depth-anything")]["selected"]
    assert not rows[("depth", "sidecar")]["selected"]


def test_the_table(capsys):
    assert main(["backends"]) == 0
    out = capsys.readouterr().out
    assert "grounded-sam2" in out and "set mask.sam2_dir" in out and out.splitlines()[0].split()[:4] == ["stage", "backend", "kind", "usable"]
    assert "track/cotracker3: a clone of github.com/facebookresearch/co-tracker" in out  # what it needs


def test_h2a_run_stops_before_any_work_naming_what_is_missing(capsys, tmp_path):
    out = tmp_path / "out"
    code = main(["run", "--videos", str(tmp_path), "--out", str(out), "--executor", "serial",
                 "--set", "depth.backend=depth-anything", "--set", "mask.backend=grounded-sam2"])
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert code == 2 and lines[0] == "h2a: error: 3 things missing for the configured models (h2a backends says where to get each):"
    assert lines[1:] == ["  depth backend 'depth-anything': Depth Anything weights: set depth.model_dir",
                         "  mask backend 'grounded-sam2': GroundingDINO weights: set mask.grounding_dino_dir",
                         "  mask backend 'grounded-sam2': SAM2 weights: set mask.sam2_dir"]  # one line per missing piece
    assert not out.exists()  # nothing written, nothing started


def test_the_paper_preset_names_every_model_and_what_it_lacks(capsys, tmp_path):
    from human2afford.presets import PAPER_MODELS

    assert main(["backends", "--preset", "paper"]) == 0
    text = capsys.readouterr().out.split("the paper's models (--preset paper):")[1]
    for m in PAPER_MODELS:
        assert f"  {m.model} ({m.role}): " in text
    assert "Metric3D v2 (metric depth of I_p): depth backend 'metric3d', missing: Metric3D: set depth.metric3d.onnx" in text
    assert "SpaTracker (points of I_p followed to I_c): track backend 'spatracker', missing: SpaTracker clone" in text
    assert "100DOH hand-object detector (per-frame hand boxes and contact states): no backend yet" in text
    assert "GMM (the contact point among the tracked points under the fingers): contact backend 'gmm', ready" in text
    out = tmp_path / "out"
    code = main(["run", "--preset", "paper", "--videos", str(tmp_path), "--out", str(out), "--executor", "serial"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and lines[0].startswith("h2a: error: 10 things missing") and len(lines) == 11
    assert {ln.split(":")[0].strip() for ln in lines[1:]} == {
        "depth backend 'metric3d'", "mask backend 'grounded-sam2'", "hand backend 'hamer'",
        "track backend 'spatracker'", "keyframes verifier 'vlm'"}
    assert not out.exists()
    assert main(["backends", "--preset", "nope"]) == 2
    assert "unknown preset 'nope'; known: paper" in capsys.readouterr().err


def test_the_preset_is_refined_by_config_and_set(tmp_path):
    from human2afford.config import load_config

    toml = tmp_path / "models.toml"
    toml.write_text('[depth.metric3d]\nonnx = "/m/metric3d.onnx"\n[mask]\nbox_threshold = 0.4\n')
    cfg = load_config(str(toml), ["mask.segment_frame=pre_contact"], preset="paper")
    assert (cfg.depth.backend, cfg.depth.metric3d.onnx, cfg.mask.backend, cfg.mask.box_threshold) == (
        "metric3d", "/m/metric3d.onnx", "grounded-sam2", 0.4)
    assert cfg.mask.segment_frame == "pre_contact" and cfg.keyframes.vlm.task == "select"
