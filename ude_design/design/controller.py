"""The continuous-time controller-observer as symbolic expressions.

One :class:`ControllerModel` for every structure (section 6: one channel per
output ``i``); each structure's builder lives in its module of
:mod:`ude_design.design.structures`:

``iol`` (eq. 4)
    ``u = B(x)^-1 (v - a(x))``, measured states, no controller state.
``iol_ude`` (eqs. 10-18)
    ``u = B(x)^-1 (v - a(x) - d_hat)``; the UDE of the IOL uncertainty (eq. 9).
``iol_udem`` (eqs. 21-24)
    ``u = B0^-1 (v - a_bar ybar - d_hat)`` with measured output derivatives ``ybar``.
``observer_iol_udem`` (eqs. 27-28)
    The same with ``ybar`` replaced by the observer state ``y_hat``.
``observer_iol_eso``
    The same with a linear extended-state observer of order ``lambda + 1``.
``iol_tdc``
    ``iol_udem``'s law with ``d`` estimated one sample late (time-delay control).

``v_i = r_i^(lam) + sum_k m_k (r_i^(k-1) - ybar_i,k)`` (eq. 6).

UDE realisation without differentiating the output (eqs. 24, 39, with the sign
of eq. 24; see the package notes): the integrator ``xi_i`` with

* ``"applied_input"`` (default, saturation-safe): ``xi' = a_bar ybar + (B0 u_applied)_i + d_hat``
  (``iol_ude``: ``a_i(x) + (B(x) u_applied)_i + d_hat``), and the observer (27)
  driven by ``u_applied`` too. Equal to the paper's form while ``u`` is not
  limited; it cannot wind up, because ``d_hat`` only sees what the plant got.
* ``"paper"``: ``xi' = v`` (eq. 24 literally).
"""

from __future__ import annotations

from . import structures
from .structures import REALISATIONS, ControllerModel, output_doc, output_unit

__all__ = ["ControllerModel", "build_controller", "STRUCTURES", "REALISATIONS", "output_doc",
           "output_unit"]

#: The registered structure names (:func:`ude_design.design.structures.names`).
STRUCTURES = structures.names()


def build_controller(analysis, structure: str, *, m_gains, L, tau, order,
                     realisation: str = "applied_input", sample_time: float | None = None,
                     discrete: dict | None = None) -> ControllerModel:
    """The controller of ``structure`` with the given per-channel gains (exact).

    Parameters
    ----------
    analysis : Analysis
    structure : str
        A registered structure name.
    m_gains, L : sequence of sequence
        Outer-loop gains (eq. 6) and estimator gains per output.
    tau, order : sequence
        UDE filter time constants and orders per output (empty without a filter).
    realisation : {"applied_input", "paper"}
    sample_time : float, optional
        Needed by discrete-native structures (``iol_tdc``) and exact designs.
    discrete : dict, optional
        ``{"form": "current" | "predictive" | None}``: the exact discrete design
        (:mod:`ude_design.design.exact`) of that observer form (None without an
        observer); None: the continuous controller.

    Returns
    -------
    ControllerModel

    Raises
    ------
    DesignError
        An unknown structure or realisation.
    """
    from ..errors import DesignError
    st = structures.get(structure)
    if realisation not in REALISATIONS:
        raise DesignError(f"ude realisation {realisation!r} is not one of {', '.join(REALISATIONS)}")
    if st.discrete_native and sample_time is None:
        raise DesignError(f"{structure} is defined in discrete time and needs the sample time")
    if discrete is not None:
        if sample_time is None:
            raise DesignError(f"an exact design of {structure} needs the sample time")
        return st.build(analysis, m_gains=m_gains, L=L, tau=tau, order=order,
                        realisation=realisation, sample_time=sample_time, discrete=discrete)
    return st.build(analysis, m_gains=m_gains, L=L, tau=tau, order=order, realisation=realisation,
                    sample_time=sample_time)
