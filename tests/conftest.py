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
