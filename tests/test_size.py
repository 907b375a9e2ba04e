"""Size: a 50-state plant goes through ``generate``; high relative degree is refused at once.

Times are measured by ``benchmarks/design_size.py``; here only completion is checked
(a generous pytest timeout guards against a hang; no test reads a clock).
"""
from __future__ import annotations

import importlib.util
import shutil
import warnings
from pathlib import Path

import pytest

from ude_design.cli import main

_spec = importlib.util.spec_from_file_location(
    "design_size", Path(__file__).resolve().parents[1] / "benchmarks" / "design_size.py")
design_size = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(design_size)


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.skipif(shutil.which("gcc") is None, reason="host C compiler missing")
def test_fifty_states_of_relative_degree_two_generate_and_compile(tmp_path, capsys):
    from ude_design.codegen.clib import load_controller
    path = tmp_path / "big50.toml"
    path.write_text(design_size.big_plant_text(50))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["generate", str(path), "-o", str(tmp_path / "lib")]) == 0
    assert "wrote " in capsys.readouterr().out
    ctl = load_controller(tmp_path / "lib", cache_dir=tmp_path / "build")   # strict flags
    # relative degree 2, first-order UDE: observer (2) and filter (1) states
    assert (ctl.nmeas, ctl.nu, ctl.nstate) == (1, 1, 3)
    assert ctl.init([0.0]) == 0
    rc, u, d_hat = ctl.step([0.01], [0.0, 0.0, 0.0])
    assert rc == 0


@pytest.mark.timeout(300)
@pytest.mark.parametrize("n", [16, 50])
def test_high_relative_degree_is_refused_at_once(tmp_path, capsys, n):
    path = tmp_path / f"chain{n}.toml"
    path.write_text(design_size.chain_text(n))
    assert main(["generate", str(path), "-o", str(tmp_path / "lib")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "beyond what double precision holds" in err
    assert not (tmp_path / "lib").exists()
