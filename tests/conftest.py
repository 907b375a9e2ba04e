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
