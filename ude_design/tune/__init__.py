"""``ude-design tune``: the estimator's knobs searched against the sampled loop's checks, a
robustness set, the noise gain and a CPU budget (``docs/tune.md``)::

    from ude_design.tune import tune
    result = tune("wing-rock")
    print(result.text())

* :mod:`.settings`: the ``[tune]`` table;
* :mod:`.knobs`: what is varied per structure, and the ``[design]`` table of a point;
* :mod:`.evaluator`: the lean evaluator of the search;
* :mod:`.search`: grid, simulation of a spread, compass search; the Pareto front;
* :mod:`.tuner`: :func:`tune` and the full check of its result;
* :mod:`.output`: text, JSON, the front's figure, the plant file's copy.
"""

from .settings import TuneSettings, tune_settings
from .tuner import SCHEMA, CpuBudget, TuneResult, full_check, tune

__all__ = ["tune", "TuneResult", "TuneSettings", "tune_settings", "full_check", "CpuBudget",
           "SCHEMA"]
