"""Shared test set-up.

The suite runs on every core (pytest-xdist, ``addopts`` in pyproject.toml). Each
worker gets a temporary folder of its own, made fresh for the run and removed at its
end: the library's default build caches (``tempfile.gettempdir()/ude_design_build``)
and every temporary file of a test or of a command it starts then never meet another
worker's (or another user's, or another run's) files.
"""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile

# BLAS on one thread, as the command line runs it (ude_design/cli.py): the suite's
# matrices are small, and two workers each spinning BLAS threads on two cores make a
# 9 x 9 expm 300 times slower. Before numpy is imported (conftest comes first).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
if _WORKER:
    _TMP = tempfile.mkdtemp(prefix=f"ude_design_tests_{_WORKER}_")
    os.environ["TMPDIR"] = _TMP              # for the commands a test starts
    tempfile.tempdir = _TMP                  # for this process
    atexit.register(shutil.rmtree, _TMP, ignore_errors=True)


# --------------------------------------------------------------- shared designs
import warnings  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def builtin_design():
    """``builtin_design(name, **overrides)``: ``load_design`` of a built-in plant (or a
    plant file path), made once per worker and shared by every test module that asks
    (``PlantFile``, ``Design`` and ``Stability`` are frozen)."""
    from ude_design.pipeline import load_design
    cache = {}

    def get(name, **overrides):
        key = (str(name), tuple(sorted((k, repr(v)) for k, v in overrides.items())))
        if key not in cache:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cache[key] = load_design(name, **overrides)
        return cache[key]
    return get


@pytest.fixture(scope="session")
def builtin_library(builtin_design):
    """``builtin_library(name, precision)``: the generated C library (``CLibrary``, text
    only) of a built-in design, made once per worker; write it with ``write_library``."""
    from ude_design.codegen.export import generate_library
    cache = {}

    def get(name, precision):
        if (name, precision) not in cache:
            cache[name, precision] = generate_library(builtin_design(name)[1], precision)
        return cache[name, precision]
    return get


#: The plant of ``verb_outputs``: a double integrator with a [robustness] table, whose
#: description carries markup (report.html must show it as text).
VERB_PLANT_DESCRIPTION = '<script>alert(1)</script> & "quoted" <b>bold</b>'


@pytest.fixture(scope="session")
def verb_outputs(tmp_path_factory):
    """Every verb run once, in this process, on one small plant (``VERB_PLANT_DESCRIPTION``):
    ``{"folder": Path, "documents": [(where, JSON object)]}``, the documents being what
    each verb prints with --json and every JSON file the verbs wrote. Shared by
    tests/test_schemas.py and tests/test_report_html.py."""
    import contextlib
    import io
    import json

    import robustness_plants as rp
    from ude_design.cli import main

    def json_of(argv):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rc = main(argv)
        assert rc in (0, 1), (argv, rc)
        return json.loads(buf.getvalue())

    tmp = tmp_path_factory.mktemp("verbs")
    base = rp.DOUBLE_INTEGRATOR.replace('description = "double integrator x\'\' = b u"',
                                        f"description = {json.dumps(VERB_PLANT_DESCRIPTION)}")
    assert base != rp.DOUBLE_INTEGRATOR
    table = ('[robustness]\nseed = 3\nsamples = 4\n[robustness.parameters]\n'
             'b = { min = 1.5, max = 2.5 }\n')
    plant = str(rp.write(tmp, base, table))
    docs = [("analyze --json", json_of(["analyze", plant, "--json"])),
            ("design --json", json_of(["design", plant, "--json"])),
            ("generate --json", json_of(["generate", plant, "-o", str(tmp / "lib"), "--json"])),
            ("verify --json", json_of(["verify", plant, "--json", "--samples", "100"])),
            ("verify --precision double --json",
             json_of(["verify", plant, "--precision", "double", "--json", "--samples", "100"])),
            ("compare --json", json_of(["compare", plant, "-o", str(tmp / "compare"), "--duration",
                                        "0.2", "--no-target", "--structures",
                                        "observer_iol_udem,iol_tdc", "--json"])),
            ("robustness --json", json_of(["robustness", plant, "-o", str(tmp / "rob"),
                                           "--workers", "1", "--json"]))]
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", plant, "-o", str(tmp / "run"), "--no-target", "--duration", "0.2",
                     "--precision", "double"]) in (0, 1)
        assert main(["report", plant, "-o", str(tmp / "report"), "--duration", "0.2"]) in (0, 1)
    for path in sorted(tmp.rglob("*.json")):
        docs.append((str(path.relative_to(tmp)), json.loads(path.read_text())))
    return {"folder": tmp, "documents": docs}
