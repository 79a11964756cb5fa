"""--preset paper end to end on the oracle stand-ins of its models, each loaded by its backend as
the real model is (a torch.hub clone and checkpoint, transformers directories with their modelling
code, an OpenAI-compatible server): the wiring of the whole pipeline, with and without sensor
depth, and errors fed to the stand-ins moving the figures they should move."""
from __future__ import annotations

import pytest

from human2afford.oracles import run_paper_bench
from human2afford.oracles.errors import OracleErrors
from human2afford.scoring import load_dataset_rows

CLIPS, SEED = 4, 0


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("bench_paper")


def _sources(score) -> set[tuple[str, str, str, str]]:
    return {(r["depth_source"], r["mask_source"].split(":")[0], r["track_source"], r["keyframe_source"])
            for r in load_dataset_rows(score["out"])}


def test_the_paper_preset_on_its_oracles_reaches_the_annotated_figures(work):
    score = run_paper_bench(work, CLIPS, SEED, True, OracleErrors(), mix="simple")
    assert score["clips_with_samples"] >= CLIPS - 1 and score["precision"] == 1.0
    assert score["uv_within_15px"] == 1.0 and score["rot_err_deg_median"] < 0.5 and score["finger_pair_acc"] == 1.0
    assert score["mask_iou_median"] >= 0.85 and score["dz_median_m"] <= 0.01
    assert score["contact_frame_abs_err_median"] <= 1
    assert score["vlm_requests"] >= score["samples"]  # the VLM picked the frames of every sample
    assert _sources(score) == {("metric3d-v2-vit-small", "grounded-sam2", "spatracker:spaT_oracle", "sidecar")}


def test_cotracker3_serves_the_preset_too(work):
    score = run_paper_bench(work, CLIPS, SEED, True, OracleErrors(), ["track.backend=cotracker3"], mix="simple")
    assert score["clips_with_samples"] >= CLIPS - 1 and score["uv_within_15px"] == 1.0
    assert {s[2] for s in _sources(score)} == {"cotracker3:cotracker3_offline"}


def test_without_sensor_depth_too(work):
    score = run_paper_bench(work, CLIPS, SEED, False, OracleErrors(), mix="simple")
    assert score["clips_with_samples"] >= CLIPS - 1
    assert score["uv_within_15px"] >= 0.9 and score["rot_err_deg_median"] < 0.5 and score["mask_iou_median"] >= 0.75
    assert score["dz_median_m"] <= 0.02
    rows = load_dataset_rows(score["out"])
    assert {r["contact_xyz_source"] for r in rows} == {"depth"}  # Metric3D's depth of I_p places the point
    assert {r["keyframe_source"] for r in rows} == {"pixels"}


def test_the_errors_move_what_they_should(work):
    truth = run_paper_bench(work, CLIPS, SEED, True, OracleErrors(), mix="simple")
    scaled = run_paper_bench(work, CLIPS, SEED, True, OracleErrors(depth_scale=1.2), mix="simple")
    # the contact point sits at 0.3-0.6 m: a fifth more depth puts it 6-12 cm deeper
    assert scaled["dz_median_m"] > 0.05 > truth["dz_median_m"]
    assert scaled["uv_within_15px"] == truth["uv_within_15px"]  # the image point does not move
    late = run_paper_bench(work, CLIPS, SEED, True, OracleErrors(vlm_wrong=1.0, vlm_wrong_frames=3), mix="simple")
    assert late["contact_frame_abs_err_median"] == 3
