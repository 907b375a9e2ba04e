"""ude-design: from a symbolic nonlinear plant to a verified UDE-based controller in embedded C.

The package is laid out by stage; data flows one way (``docs/architecture.md``):

* :mod:`ude_design.model`: expressions, plants, plant files, the Lie tape, the analysis;
* :mod:`ude_design.design`: gains, controller structures, discretisation, linear models,
  stability and the verdict checks;
* :mod:`ude_design.codegen`: the CasADi graph, the C printer and library writer, the
  ctypes handle, the independent reference controller;
* :mod:`ude_design.target`: cross builds for the boards, size and timing;
* :mod:`ude_design.sim`: the plant simulation with the C in the loop, scenarios, metrics;
* :mod:`ude_design.verify`: the C against the symbolic model, on the host and on the target;
* :mod:`ude_design.report`: figures, tables, summaries;
* :mod:`ude_design.pipeline` and :mod:`ude_design.run` chain the stages; :mod:`ude_design.cli`
  parses the command line.

The main entry points of each stage are also available here (imported on first use)::

    from ude_design import make_plant, analyze, DesignSpec, analyze_stability, to_control
    from ude_design.design import design      # the function (the subpackage has its name)
    from ude_design import tune_design        # ude_design.tune.tune (docs/tune.md)
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Public name -> module that defines it (imported lazily: ``import ude_design`` stays cheap).
_API = {
    "make_plant": "ude_design.model.plant",
    "load_plant_file": "ude_design.model.plantfile",
    "analyze": "ude_design.model.analysis",
    "DesignSpec": "ude_design.design.spec",
    "analyze_stability": "ude_design.design.stability",
    "load_design": "ude_design.design.load",
    "generate_library": "ude_design.codegen.export",
    "write_library": "ude_design.codegen.export",
    "load_controller": "ude_design.codegen.clib",
    "verify_library": "ude_design.verify.host",
    "simulate": "ude_design.sim.simulate",
    "tune_design": "ude_design.tune.tuner",
    "TuneResult": "ude_design.tune.tuner",
    "to_control": "ude_design.design.control_models",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'ude_design' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
