"""The installed package holds every subpackage of ude_design/ and the data packages.

``pip wheel . --no-deps`` builds the wheel as ``pip install .`` would; its file list is
compared with the source tree, so that a new subpackage cannot silently drop out.
"""
from __future__ import annotations

import importlib.util
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _can_build_without_isolation() -> bool:
    try:
        import setuptools
        major = int(setuptools.__version__.split(".")[0])
    except Exception:  # noqa: BLE001
        return False
    return major >= 68 and importlib.util.find_spec("wheel") is not None


@pytest.mark.slow
def test_wheel_holds_every_subpackage_and_the_data(tmp_path):
    # build from a copy: an in-tree build writes build/ and *.egg-info into the source tree
    import shutil
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.so", "*.o", "results")
    for item in ("ude_design", "codegen", "examples", "benchmarks", "setup.py", "pyproject.toml",
                 "README.md", "LICENSE"):
        if (ROOT / item).is_dir():
            shutil.copytree(ROOT / item, src / item, ignore=ignore)
        else:
            shutil.copy2(ROOT / item, src / item)
    out = tmp_path / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(out)]
    if _can_build_without_isolation():
        cmd.insert(5, "--no-build-isolation")
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheels = list(out.glob("ude_design-*.whl"))
    assert len(wheels) == 1
    names = set(zipfile.ZipFile(wheels[0]).namelist())
    packages = sorted(p.parent.relative_to(ROOT).as_posix()
                      for p in (ROOT / "ude_design").rglob("__init__.py"))
    assert "ude_design/design/structures" in packages
    for pkg in packages:
        assert f"{pkg}/__init__.py" in names, pkg
        for mod in (ROOT / pkg).glob("*.py"):
            assert f"{pkg}/{mod.name}" in names, f"{pkg}/{mod.name}"
    # the data packages mapped from the top-level folders
    for pkg, folder, pattern in [("ude_design/_examples", "examples", "*.toml"),
                                 ("ude_design/_codegen", "codegen", "**/*.c"),
                                 ("ude_design/_baseline", "benchmarks/baseline", "*.c")]:
        files = [p.relative_to(ROOT / folder).as_posix() for p in (ROOT / folder).glob(pattern)]
        assert files, folder
        for f in files:
            assert f"{pkg}/{f}" in names, f"{pkg}/{f}"
    assert any(n.endswith("entry_points.txt") for n in names)
    # PEP 561: the type hints ship with the package; the licence travels with the wheel
    assert "ude_design/py.typed" in names
    assert "ude_design/__main__.py" in names
    licences = [n for n in names if ".dist-info/" in n and n.rsplit("/", 1)[-1] == "LICENSE"]
    assert licences, sorted(n for n in names if ".dist-info/" in n)
    text = zipfile.ZipFile(wheels[0]).read(licences[0]).decode()
    assert text.startswith("MIT License") and "The ude-design developers" in text
    meta = zipfile.ZipFile(wheels[0]).read(
        next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "Classifier: License :: OSI Approved :: MIT License" in meta
    assert "Classifier: Typing :: Typed" in meta
