"""The FAIL part of the linear verdict alone, without margins, searches or figures.

``generate`` writes a library for an unstable loop only with a warning; for that it
needs to know whether the linear verdict (:meth:`~ude_design.design.stability.Stability.verdict`)
is FAIL, not the margins, the largest stable sample times or the fragility checks of
:func:`~ude_design.design.stability.analyze_stability`. A verdict FAILs exactly when a
set of :data:`~ude_design.design.stability.VERDICT_SETS` is unstable: the implemented
and the sampled loops with the nominal plant, and with the true plant when it has an
equilibrium and does not vary in time (else its sets only warn). :func:`linear_fail`
computes those four sets, at the same loop equilibria, and nothing else.
"""

from __future__ import annotations

from .equilibrium import ControllerFunctions, loop_equilibrium
from .stability import SET_LABELS, _is_stable, _loop_sets, _worst_text

__all__ = ["linear_fail"]


def linear_fail(design) -> list:
    """The reasons the linear verdict of ``design`` is FAIL (empty: it is not), in the
    words of :meth:`~ude_design.design.stability.Stability.verdict`.

    Parameters
    ----------
    design : Design

    Returns
    -------
    list of str
    """
    fns = ControllerFunctions(design)
    out = []
    for which in ("nominal", "true"):
        point = loop_equilibrium(design, which, ctrl=fns)
        if which == "true" and (point.frozen or not point.found):
            continue
        _, _, cont, disc = _loop_sets(design, point, fns)
        for key, vals, discrete in ((f"implemented_{which}_plant", cont, False),
                                    (f"discrete_{which}_plant", disc, True)):
            if _is_stable(vals, discrete) is False:
                out.append(f"{SET_LABELS[key]}: unstable (max {_worst_text(key, vals)})")
    order = ("implemented_nominal_plant", "discrete_nominal_plant", "implemented_true_plant",
             "discrete_true_plant")
    return sorted(out, key=lambda r: next((i for i, k in enumerate(order)
                                           if r.startswith(SET_LABELS[k] + ":")), len(order)))
