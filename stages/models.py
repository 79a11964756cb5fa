"""Model backends: the stage backends that run a foundation model (weights the user supplies).

A model backend splits its work in three so that ``workers/pools.py`` can serve the model from a
Ray actor pool without the stage knowing about Ray:

- ``prepare(record) -> list[item]``: the model inputs of one record (picklable: numpy arrays),
  in the stage's process;
- ``batch_infer(items) -> list[output]``: the model itself, on a batch of items from any number of
  clips; runs in a pool actor (loaded once per actor by ``load(device)``) or, when no pool is
  attached (serial executor, tests), in this process;
- ``finish(record, outputs) -> list[Out]``: the output records of one record.

``requirements()`` says what is missing (package, weights file, endpoint) so that ``h2a run`` stops
with one clear line before any work starts (:func:`check_backends`).
"""
from __future__ import annotations

import ast
import importlib.util
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, ClassVar

from human2afford.config import ConfigError, PipelineConfig
from stages.base import Backend, Stage
from schemas.arrow import Record

Infer = Callable[[list[Any]], list[Any]]


# how to install what is not on PyPI under its import name
INSTALL_HINTS = {"hamer": "clone github.com/geopavlakos/hamer and pip install -e it",
                 "skimage": "pip install scikit-image", "pytorch_lightning": "pip install pytorch-lightning",
                 "onnxruntime": "pip install onnxruntime (or onnxruntime-gpu)"}


def missing_packages(*names: str) -> list[str]:
    """``package X is not installed`` for each importable name that is not."""
    return [f"python package {n!r} is not installed ({INSTALL_HINTS.get(n, f'pip install {n}')})" for n in names
            if importlib.util.find_spec(n) is None]


def missing_path(path: str | None, what: str, setting: str, *inside: str) -> list[str]:
    """Why ``path`` (a file or a directory holding ``inside`` files) cannot be used, if it cannot."""
    if not path:
        return [f"{what}: set {setting}"]
    p = Path(path).expanduser()
    if not p.exists():
        return [f"{what}: {p} does not exist ({setting})"]
    return [f"{what}: {p / name} is missing ({setting})" for name in inside if not (p / name).exists()]


def hub_missing(repo_dir: str | None, entry: str, what: str, setting: str) -> list[str]:
    """Why a local torch.hub clone cannot give ``entry``: no directory or hubconf.py, no such entry
    point, or a package its ``dependencies`` list names is not installed (torch.hub.load refuses
    to load without them). ``setting``: the config section (``track.cotracker``)."""
    problems = missing_path(repo_dir, what, f"{setting}.repo_dir", "hubconf.py")
    if problems:
        return problems
    path = Path(repo_dir).expanduser() / "hubconf.py"
    try:
        tree = ast.parse(path.read_text())
    except (SyntaxError, ValueError) as e:
        return [f"{path} does not parse ({type(e).__name__}: {e})"]
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    if entry not in names:
        listed = ", ".join(sorted(n for n in names if not n.startswith("_"))) or "none"
        problems.append(f"{path} has no entry point {entry!r} ({setting}.model; it has: {listed})")
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "dependencies" for t in node.targets):
            try:
                problems += missing_packages(*ast.literal_eval(node.value))
            except ValueError:
                pass  # not a literal list: torch.hub will say
    return problems


def load_hub_model(repo_dir: str, entry: str, **kwargs):
    """``torch.hub.load(repo_dir, entry, source="local", **kwargs)``: the clone's own code, no download."""
    import torch

    return torch.hub.load(str(Path(repo_dir).expanduser()), entry, source="local", **kwargs)


@contextmanager
def working_directory(path: Path):
    """Run the block in ``path`` (a model's code that reads files relative to the working
    directory), then return to where the process was."""
    here = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(here)


def pick_device(wanted: str) -> str:
    """``auto``: CUDA when this process sees a GPU, else the CPU fallback."""
    if wanted != "auto":
        return wanted
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


class ModelBackend(Backend):
    """A backend whose model can be served by an actor pool (``pooled``)."""

    pooled: ClassVar[bool] = True
    batches: ClassVar[bool] = True
    # what the user supplies (weights, clone, where to get them, the settings); `h2a backends` shows it
    needs: ClassVar[str] = ""

    def __init__(self, config, context):
        super().__init__(config, context)
        self.infer: Infer | None = None  # set by workers/pools.attach to a pool; else the local model
        self._loaded = False
        self._prefetched: dict[int, Any] = {}

    # --- to implement ------------------------------------------------------------------
    def requirements(self) -> list[str]:
        """What is missing for this backend to run, one user-facing line each (empty: usable)."""
        return []

    def load(self, device: str) -> None:
        """Load the model onto ``device`` ("cpu", "cuda", "cuda:1"); once per process or actor."""

    def prepare(self, record: Record) -> list[Any]:
        raise NotImplementedError

    def batch_infer(self, items: list[Any]) -> list[Any]:
        raise NotImplementedError

    def finish(self, record: Record, outputs: list[Any]) -> list[Record]:
        raise NotImplementedError

    # --- the machinery -------------------------------------------------------------------
    def unsupported(self, record: Record) -> str | None:
        missing = self.requirements()  # h2a run checked them at start; a stage built by hand may not have
        return "; ".join(missing) if missing else None

    def local_infer(self, items: list[Any]) -> list[Any]:
        if not self._loaded:
            self.load(pick_device("auto"))
            self._loaded = True
        return self.batch_infer(items)

    def run_model(self, items: list[Any]) -> list[Any]:
        return (self.infer or self.local_infer)(items) if items else []

    def prefetch(self, records: list[Record]) -> None:
        """Run the model once over the items of all ``records`` (one batch across the clips); a
        record whose preparation fails keeps its exception, raised again by :meth:`process`."""
        self._prefetched = {}
        prepared: list[tuple[Record, list[Any]]] = []
        for record in records:
            try:
                prepared.append((record, self.prepare(record)))
            except Exception as e:  # noqa: BLE001 -- re-raised per record in process()
                self._prefetched[id(record)] = e
        flat = [item for _, items in prepared for item in items]
        try:
            outputs = self.run_model(flat)
        except Exception as e:  # noqa: BLE001 -- the batch failed: every record of it says why
            for record, _ in prepared:
                self._prefetched[id(record)] = e
            return
        at = 0
        for record, items in prepared:
            self._prefetched[id(record)] = outputs[at:at + len(items)]
            at += len(items)

    def process(self, record: Record) -> list[Record]:
        done = self._prefetched.pop(id(record), None)
        if isinstance(done, Exception):
            raise done
        if done is None:
            done = self.run_model(self.prepare(record))
        return self.finish(record, done)


def configured_model_backends(cfg: PipelineConfig, stages) -> list[tuple[type[Stage], type[ModelBackend]]]:
    """The (stage, backend class) pairs a run will use that are model backends: those named in the
    config (``auto`` never picks a model backend)."""
    pairs = []
    for stage in stages:
        name = cfg.stage_config(stage.name).backend
        if name != "auto":
            cls = stage.registry.get(name)
            if isinstance(cls, type) and issubclass(cls, ModelBackend):
                pairs.append((stage, cls))
    return pairs


def check_backends(cfg: PipelineConfig, stages) -> None:
    """Raise :class:`ConfigError` naming every missing file, package or endpoint of the model
    backends the config names, before any work starts."""
    from human2afford.storage import Storage, StorageOptions
    from stages.base import StageContext

    problems = []
    for stage, cls in configured_model_backends(cfg, stages):
        backend = cls(cfg.stage_config(stage.name), StageContext(Storage(StorageOptions()), ""))
        problems += [f"{stage.name} backend {cls.name!r}: {p}" for p in backend.requirements()]
    problems += verifier_problems(cfg)
    if problems:
        raise ConfigError(f"{len(problems)} thing{'s' if len(problems) > 1 else ''} missing for the configured models "
                          "(h2a backends says where to get each):\n" + "\n".join(f"  {p}" for p in problems))


def verifier_problems(cfg: PipelineConfig) -> list[str]:
    """What the configured keyframes verifier lacks (endpoint, model, API key variable)."""
    from stages.keyframes import VERIFIERS

    verifier = VERIFIERS.get(cfg.keyframes.verifier)
    if verifier is None or not hasattr(verifier, "requirements"):
        return []
    return [f"keyframes verifier {cfg.keyframes.verifier!r}: {p}" for p in verifier.requirements(cfg.keyframes)]
