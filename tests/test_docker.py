"""The container images install what `make install` installs: the same torch version, the package,
mediapipe's pinned wheel without its dependencies, and the same source folders."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _pins(text: str) -> dict[str, str]:
    """{package: the install line's spec} for torch, mediapipe and the project itself."""
    pins = {}
    for line in re.findall(r"pip install[^\n&\\]*", text):
        if m := re.search(r"torch==([\w.]+)", line):
            pins["torch"] = m.group(1)
        if m := re.search(r"mediapipe==([\w.]+)", line):
            pins["mediapipe"] = m.group(1) + (" --no-deps" if "--no-deps" in line else "")
        if re.search(r"\s'?\.(\[[^\]]*\])?'?(\s|$)", line):  # `pip install .`, `-e '.[test]'`
            pins["project"] = "yes"
    return pins


def test_the_images_install_what_make_installs():
    make = _pins((ROOT / "Makefile").read_text())
    assert make == {"torch": "2.13.0", "mediapipe": "0.10.14 --no-deps", "project": "yes"}
    for name in ("Dockerfile", "Dockerfile.gpu"):
        text = (ROOT / "docker" / name).read_text()
        assert _pins(text) == make, name
        copied = set(re.findall(r"^COPY (\w+) \./\1$", text, re.M))
        assert copied == {"human2afford", "stages", "schemas", "workers", "manifests"}, name  # the packages pyproject finds
    gpu = (ROOT / "docker" / "Dockerfile.gpu").read_text()
    assert "download.pytorch.org/whl/cu" in gpu and "onnxruntime-gpu" in gpu


def test_the_packaged_folders_are_the_ones_pyproject_finds():
    include = re.search(r'include = \[(.*?)\]', (ROOT / "pyproject.toml").read_text()).group(1)
    assert {p.strip(' "*') for p in include.split(",")} == {"human2afford", "stages", "schemas", "workers", "manifests"}
