"""``h2a backends``: every stage's registered backends (and the keyframes verifiers), whether each
is usable here and now under the given config, and what is missing (package, weights, endpoint)."""
from __future__ import annotations

import json

from human2afford.config import PipelineConfig
from human2afford.dag import DROID_STAGES, STAGES
from human2afford.storage import Storage, StorageOptions
from stages.base import StageContext
from stages.models import ModelBackend


def backend_rows(cfg: PipelineConfig) -> list[dict]:
    """One row per (stage, backend): stage, backend, kind (offline | model | verifier), selected
    (the config names it, or ``auto`` may pick it), usable, missing (list of lines), needs (what the
    user supplies for a model backend or verifier, and where it comes from; "" for the offline ones)."""
    from stages.keyframes import VERIFIERS

    context = StageContext(Storage(StorageOptions()), "")
    rows = []
    for stage in STAGES + DROID_STAGES:
        section = cfg.stage_config(stage.name)
        for name in stage.registry.names():
            cls = stage.registry.get(name)
            model = issubclass(cls, ModelBackend)
            missing = cls(section, context).requirements() if model else []
            rows.append({"stage": stage.name, "backend": name, "kind": "model" if model else "offline",
                         "selected": section.backend == name or (section.backend == "auto" and not model),
                         "usable": not missing, "missing": missing, "needs": cls.needs if model else ""})
    for name, cls in VERIFIERS.items():
        missing = cls.requirements(cfg.keyframes) if hasattr(cls, "requirements") else []
        rows.append({"stage": "keyframes.verifier", "backend": name, "kind": "offline" if name == "none" else "verifier",
                     "selected": cfg.keyframes.verifier == name, "usable": not missing, "missing": missing,
                     "needs": getattr(cls, "needs", "")})
    return rows


def format_rows(rows: list[dict]) -> str:
    lines = [f"{'stage':<19} {'backend':<15} {'kind':<8} {'usable':<6}  missing"]
    for r in rows:
        mark = "*" if r["selected"] else " "
        lines.append(f"{r['stage']:<19} {r['backend'] + mark:<15} {r['kind']:<8} {'yes' if r['usable'] else 'no':<6}  "
                     + ("; ".join(r["missing"]) or "-"))
    lines.append("* selected by this config (auto: the offline backends, in order)")
    needs = [r for r in rows if r["needs"] and not r["usable"]]
    if needs:
        lines += ["", "what the unusable model backends need:"]
        lines += [f"  {r['stage']}/{r['backend']}: {r['needs']}" for r in needs]
    return "\n".join(lines)


def paper_rows(cfg: PipelineConfig, rows: list[dict]) -> list[dict]:
    """One row per model of the paper (presets.PAPER_MODELS): the backend that runs it here, whether
    it is usable under ``cfg``, what is missing and where to get it; or that it has no backend
    yet and what the preset uses instead."""
    from human2afford.presets import PAPER_MODELS

    by_key = {(r["stage"], r["backend"]): r for r in rows}
    out = []
    for m in PAPER_MODELS:
        row = by_key.get((m.stage, m.backend)) if m.backend else None
        out.append({"model": m.model, "role": m.role, "stage": m.stage, "backend": m.backend,
                    "usable": bool(row and row["usable"]), "missing": row["missing"] if row else [],
                    "needs": row["needs"] if row else "", "instead": m.instead,
                    "selected": bool(row and row["selected"])})
    return out


def format_paper(models: list[dict]) -> str:
    lines = ["the paper's models (--preset paper):"]
    for m in models:
        if m["backend"] is None:
            lines.append(f"  {m['model']} ({m['role']}): no backend yet; the preset uses {m['instead']}")
            continue
        state = "ready" if m["usable"] else "missing: " + "; ".join(m["missing"])
        lines.append(f"  {m['model']} ({m['role']}): {m['stage']} backend {m['backend']!r}, {state}")
        if not m["usable"] and m["needs"]:
            lines.append(f"      get: {m['needs']}")
    return "\n".join(lines)


def run_backends(cfg: PipelineConfig, as_json: bool, paper: bool = False) -> int:
    rows = backend_rows(cfg)
    if as_json:
        print(json.dumps({"backends": rows, "paper": paper_rows(cfg, rows)} if paper else rows, indent=1))
    else:
        print(format_rows(rows) + ("\n\n" + format_paper(paper_rows(cfg, rows)) if paper else ""))
    return 0
