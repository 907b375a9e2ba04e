"""The public API's type hints: complete (every parameter and return annotated) and
consistent (mypy on the modules that define it, with the ``[tool.mypy]`` configuration
of pyproject.toml). The package ships them (``ude_design/py.typed``, PEP 561)."""
from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import ude_design

ROOT = Path(__file__).resolve().parents[1]

#: module -> the public functions it defines: the names ``ude_design`` exports and the
#: stage functions of the README's pipeline table. Not yet here: ``load_controller``
#: (``**build``) and ``simulate`` (``design``, ``lib_dir``, ``cache_dir``), whose modules
#: are being changed for the build cache.
PUBLIC = {
    "ude_design.model.plant": ["make_plant"],
    "ude_design.model.plantfile": ["load_plant_file"],
    "ude_design.model.analysis": ["analyze"],
    "ude_design.design.spec": ["design", "DesignSpec.from_table", "DesignSpec.with_overrides"],
    "ude_design.design.stability": ["analyze_stability"],
    "ude_design.design.load": ["load_design"],
    "ude_design.design.equivalence": ["eso_of_ude"],
    "ude_design.codegen.export": ["generate_library", "write_library"],
    "ude_design.verify.host": ["verify_library"],
    "ude_design.verify.pil": ["pil_verify"],
    "ude_design.target.cross": ["size_report"],
    "ude_design.report.design_figures": ["design_figures"],
    "ude_design.report.cases": ["plants_report", "paper_report"],
    "ude_design.sim.robustness.campaign": ["run_campaign"],
    "ude_design.compare": ["compare"],
    "ude_design.tune.tuner": ["tune_design"],
    "ude_design.design.control_models": ["to_control"],
    "ude_design.jsonout": ["document", "dumps", "encode", "schema_id"],
}


def _function(module: str, name: str):
    obj = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("module,name", [(m, n) for m, names in PUBLIC.items() for n in names])
def test_public_functions_are_fully_annotated(module, name):
    sig = inspect.signature(_function(module, name))
    missing = [p.name for p in sig.parameters.values()
               if p.annotation is inspect.Parameter.empty and p.name not in ("self", "cls")]
    assert not missing, f"{module}.{name}: parameters without a type hint: {missing}"
    assert sig.return_annotation is not inspect.Signature.empty, f"{module}.{name}: no return type"


def test_the_exported_names_are_covered():
    # every function ude_design exports is in PUBLIC (classes are checked by mypy)
    covered = {n.split(".")[-1] for names in PUBLIC.values() for n in names}
    pending = {"load_controller", "simulate"}
    for name in ude_design.__all__:
        if name == "__version__":
            continue
        obj = getattr(ude_design, name)
        if inspect.isfunction(obj):
            assert name in covered | pending, name


@pytest.mark.slow
def test_mypy_checks_the_public_modules(tmp_path):
    pytest.importorskip("mypy")
    files = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]["files"]
    for module in PUBLIC:
        assert module.replace(".", "/") + ".py" in files, module
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
         "--cache-dir", str(tmp_path / "cache"), "--no-error-summary", "--hide-error-context"],
        capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
