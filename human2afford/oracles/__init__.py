"""Oracle stand-ins for the paper's models, and the run of ``--preset paper`` on them.

Each stand-in is loaded by its backend exactly as the real model is (``metric3d.py``: a torch.hub
clone and checkpoint; ``cotracker.py``: likewise; ``spatracker.py``: a clone with its predictor
module; ``grounding.py``: transformers directories with
their modelling code; ``vlm.py``: an OpenAI-compatible server), receives what the real model
receives, and answers from the synthetic clip's truth (``truth.py``), spoiled as ``errors.py``
says. With no errors, ``--preset paper`` on them must reach the annotated path's figures: that
proves the wiring of the whole pipeline without any weights. With errors, it is the error budget:
how good each model must be for the curated labels to hold.

The hand stage runs on the sidecar's (true) joints: HaMeR's stand-in is not written yet.

``h2a bench-paper`` (:func:`run_paper_bench`) synthesises the clips, writes the stand-ins, runs the
preset on them and scores the samples against the truth.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from human2afford.oracles.errors import OracleErrors


def oracle_overrides(work: Path, truth_dir: Path, errors: OracleErrors, vlm_url: str) -> list[str]:
    """The ``--set`` lines that point ``--preset paper`` at stand-ins (written under ``work``)
    answering from the clips in ``truth_dir``."""
    from human2afford.oracles import cotracker, grounding, metric3d, spatracker

    spoil = errors.model_dump()
    m3d_dir, m3d_ckpt = metric3d.write_clone(work / "metric3d", truth_dir, spoil)
    co_dir, co_ckpt = cotracker.write_clone(work / "co-tracker", truth_dir, spoil)
    gd_dir, sam_dir = grounding.write_models(work / "grounded-sam2", truth_dir, spoil)
    spa_dir, spa_ckpt = spatracker.write_clone(work / "SpaTracker", truth_dir, spoil)
    return [f"depth.metric3d.repo_dir={json.dumps(str(m3d_dir))}", f"depth.metric3d.checkpoint={json.dumps(str(m3d_ckpt))}",
            f"track.cotracker.repo_dir={json.dumps(str(co_dir))}", f"track.cotracker.checkpoint={json.dumps(str(co_ckpt))}",
            f"track.spatracker.repo_dir={json.dumps(str(spa_dir))}", f"track.spatracker.checkpoint={json.dumps(str(spa_ckpt))}",
            f"mask.grounding_dino_dir={json.dumps(str(gd_dir))}", f"mask.sam2_dir={json.dumps(str(sam_dir))}",
            "mask.trust_remote_code=true", f"keyframes.vlm.endpoint={json.dumps(vlm_url)}",
            "keyframes.vlm.model=oracle", f"keyframes.vlm.cache_dir={json.dumps(str(work / 'vlm-cache'))}",
            "hand.backend=sidecar"]


def without_depth(truth_dir: Path, to: Path) -> Path:
    """A view of the clips in ``truth_dir`` with the sidecars' depth taken out (the videos, truth
    and masks hard-linked, or copied): the monocular input of the no-depth run."""
    to.mkdir(parents=True, exist_ok=True)
    for path in truth_dir.iterdir():
        if path.name.endswith(".depth.npz"):
            continue
        target = to / path.name
        if path.suffix == ".json" and not path.name.endswith(".gt.json"):
            data = json.loads(path.read_text())
            data.pop("depth", None)
            target.write_text(json.dumps(data))
        elif not target.exists():
            try:  # a hard link: ingest follows no symlink out of its input root
                os.link(path, target)
            except OSError:
                shutil.copy2(path, target)
    return to


def run_paper_bench(work: Path, clips: int, seed: int, depth: bool, errors: OracleErrors,
                    extra_sets: list[str] = (), executor: str = "serial", workers: int | None = None,
                    mix: str = "kitchen") -> dict:
    """Synthesise ``clips`` clips of ``mix`` (kept across calls in ``work``), run ``--preset paper`` on the
    stand-ins with ``errors``, and score the samples against the truth. Returns the score
    (``scoring.score_dataset``) with ``errors``, ``seconds`` and the run's report."""
    from human2afford.config import digest, load_config
    from human2afford.oracles.vlm import OracleVlmServer
    from human2afford.pipeline import run_pipeline
    from human2afford.scoring import load_dataset_rows, score_dataset
    from human2afford.synth import generate

    work = Path(work)
    truth = work / f"clips-{mix}-{clips}-{seed}"
    if not (truth / "done").exists():
        shutil.rmtree(truth, ignore_errors=True)
        generate(truth, clips, seed=seed, mix=mix)
        (truth / "done").write_text("")
    videos = truth if depth else without_depth(truth, work / f"{truth.name}-no-depth")
    tag = f"{mix}-{clips}-{seed}-{'depth' if depth else 'no-depth'}-{digest([errors.model_dump(), list(extra_sets)], 8)}"
    run_dir, out = work / f"oracles-{tag}", work / f"out-{tag}"
    shutil.rmtree(run_dir, ignore_errors=True)
    shutil.rmtree(out, ignore_errors=True)
    server = OracleVlmServer(truth, errors)
    try:
        sets = oracle_overrides(run_dir, truth, errors, server.url) + list(extra_sets)
        cfg = load_config(None, sets, preset="paper", executor=executor, num_workers=workers, progress=False)
        started = time.perf_counter()
        report = run_pipeline(cfg, str(videos), str(out))
        seconds = time.perf_counter() - started
    finally:
        server.close()
    score = score_dataset(load_dataset_rows(out), videos, profile="annotated" if depth else "no-depth")
    graded = [d for d in score["details"] if d["samples"] and d.get("contact_frame_abs_err") is not None]
    late = sum(d["contact_frame_abs_err"] > 1 for d in graded) / len(graded) if graded else None
    return {**score, "contact_frame_err_over_1": late, "errors": errors.model_dump(), "seconds": seconds, "vlm_requests": server.vlm.requests,
            "report": report, "out": str(out)}
