"""python-control objects of a design.

* :func:`linear_loops`: the linearised closed loops (implemented, UDE form; with
  the true plant; with the nominal plant) as ``StateSpace`` (input: reference
  entries; outputs: ``y`` then ``u``), see :func:`ude_design.design.stability.state_space`.
* :func:`closed_loop_iosystem`: the nonlinear sampled-data closed loop (real
  plant + the reference controller) as one discrete-time ``NonlinearIOSystem``
  with ``dt`` = the sample time. Its state is ``[x; s]`` (plant, controller), its
  input the reference vector, its outputs ``[y; u]``; the update integrates the
  plant by RK4 with ``substeps`` steps, the control held.
"""

from __future__ import annotations

import control
import numpy as np

from .plantsim import PlantModel
from ..codegen.reference import ReferenceController
from ..design.stability import state_space

__all__ = ["linear_loops", "closed_loop_iosystem"]


def linear_loops(design) -> dict:
    return {w: state_space(design, w) for w in ("implemented", "implemented_true_plant", "nominal")}


def closed_loop_iosystem(design, *, which: str = "true", substeps: int = 4) -> control.NonlinearIOSystem:
    plant = PlantModel(design, which)
    ctl = ReferenceController(design)
    n, ns = plant.n, ctl.nstate
    T = design.sample_time

    def _u(t, z, r):
        x, s = z[:n], z[n:]
        meas = plant.measure(x, t)
        u, _ = ctl.output(s, meas, r)
        return np.asarray(u, float).reshape(-1), meas

    def update(t, z, r, params):
        x, s = z[:n], z[n:]
        u, meas = _u(t, z, r)
        s_next, _ = ctl.update(s, meas, r, u)
        x_next = plant.advance(x, u, t, T, substeps)
        return np.concatenate([x_next, np.asarray(s_next, float).reshape(-1)])

    def output(t, z, r, params):
        u, _ = _u(t, z, r)
        return np.concatenate([plant.outputs(z[:n], t), u])

    names = [str(s) for s in design.plant.states] + [f"s{i}" for i in range(ns)]
    outs = [str(o) for o in design.plant.output_names] + [str(u) for u in design.plant.inputs]
    return control.NonlinearIOSystem(update, output, inputs=ctl.nref, outputs=outs, states=names,
                                     dt=T, name=f"{design.name}_closed_loop")


def initial_state(design, x0, which: str = "true") -> np.ndarray:
    """``[x0; s0]`` with the controller started at the first measurement."""
    plant = PlantModel(design, which)
    ctl = ReferenceController(design)
    return np.concatenate([np.asarray(x0, float), ctl.init(plant.measure(np.asarray(x0, float), 0.0))])
