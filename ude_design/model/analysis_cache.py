"""The analysis of a plant, cached by content across verbs and runs.

Every verb (``analyze``, ``design``, ``generate``, ``verify``, ``target``, ``run``)
starts from the analysis of the plant file (:func:`~ude_design.model.analysis.analyze`).
:func:`cached_analysis` keeps it in the per-user cache of :mod:`ude_design.cache`
(``<cache root>/analysis``, guarded as the build cache is: a folder of the user's own,
mode 0700, each object beside a record of its full key and the SHA-256 of its bytes),
so the second verb on the same plant file does not pay again.

The key is the SHA-256 of everything the analysis is computed from: the plant (every
field, SymPy expressions in ``srepr``, so numbers in full precision), the analysis
options (``known_linear``, ``b0``), the versions of ude-design, Python, SymPy, CasADi
and NumPy, and the bytes of the ``ude_design/model`` sources. An entry whose record
does not match, or that does not load, is computed afresh and replaced. The
warnings of the analysis are issued again on a hit, as :func:`analyze` issues them.
``UDE_DESIGN_ANALYSIS_CACHE=0`` turns the cache off; a cache folder that fails its
checks is not used (the analysis is computed, nothing is written).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pickle
import platform
import warnings
from pathlib import Path

__all__ = ["cached_analysis", "analysis_key"]

_SOURCES: str | None = None


def _sources_digest() -> str:
    global _SOURCES
    if _SOURCES is None:
        h = hashlib.sha256()
        for p in sorted(Path(__file__).resolve().parent.glob("*.py")):
            h.update(p.name.encode() + b"\0" + p.read_bytes())
        _SOURCES = h.hexdigest()
    return _SOURCES


def _canonical(v):
    import sympy as sp
    if isinstance(v, sp.Basic):
        return sp.srepr(v)
    if isinstance(v, (tuple, list)):
        return [_canonical(x) for x in v]
    if isinstance(v, dict):
        return [[_canonical(k), _canonical(x)] for k, x in v.items()]
    return repr(v)


def analysis_key(plant, options: dict) -> str:
    """The SHA-256 (hex) of the plant, the options and the code (module docstring)."""
    import casadi
    import numpy
    import sympy

    from .. import __version__
    body = {
        "plant": [[f.name, _canonical(getattr(plant, f.name))] for f in dataclasses.fields(plant)],
        "options": _canonical(dict(sorted(options.items()))),
        "versions": [__version__, platform.python_version(), sympy.__version__,
                     casadi.__version__, numpy.__version__],
        "sources": _sources_digest(),
    }
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def cached_analysis(plant, **options):
    """:func:`~ude_design.model.analysis.analyze` of ``plant`` with ``options``, from the
    cache when an entry of the same key is there (module docstring)."""
    from ..cache import cache_dir, cached_object
    from ..errors import BuildError
    from .analysis import UdeDesignWarning, analyze

    if os.environ.get("UDE_DESIGN_ANALYSIS_CACHE", "1") == "0":
        return analyze(plant, **options)
    try:
        cache = cache_dir(sub="analysis")
    except BuildError:
        return analyze(plant, **options)
    key = analysis_key(plant, options)
    computed = []

    def build(path):
        computed.append(analyze(plant, **options))
        path.write_bytes(pickle.dumps(computed[0], protocol=pickle.HIGHEST_PROTOCOL))

    name = f"analysis_{key[:32]}.pickle"
    try:
        obj = cached_object(cache, name, key, build)
    except (OSError, pickle.PicklingError, TypeError, AttributeError):
        return computed[0] if computed else analyze(plant, **options)
    if computed:
        return computed[0]
    try:
        an = pickle.loads(obj.read_bytes())
    except Exception:                   # noqa: BLE001 - a stale or foreign entry: recompute
        an = None
    if an is None or getattr(an, "plant", None) != plant:
        return analyze(plant, **options)
    for text in an.warnings:
        warnings.warn(text, UdeDesignWarning, stacklevel=2)
    return an
