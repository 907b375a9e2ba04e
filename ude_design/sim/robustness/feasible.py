"""The input each campaign sample needs at its final setpoint (the ``infeasible`` class).

For a constant final setpoint ``r_f`` and a time-invariant true plant, a sample's
equilibrium solves, in ``w = (x, u)``,

    F(x, S u, theta(p)) = 0,      c(x, theta(p)) = r_f

(``n + m`` equations, :mod:`.model`'s plant with the sample's parameters ``p``) by
Newton's method from the operating point and input, all samples together. A
sample whose equilibrium input lies outside the design's saturation limits cannot
hold the setpoint with any controller: it is ``infeasible``, and the input it would
need is recorded. A sample whose iteration does not converge (no equilibrium near
the operating point, or a singular Jacobian) is not judged.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...model.bridge import to_casadi
from ...model.plant import TIME

__all__ = ["EquilibriumInputs"]


class EquilibriumInputs:
    """Batched equilibrium inputs of one design's campaign plant (module docstring)."""

    def __init__(self, design, sp_plant):
        plant = design.plant
        n, m = plant.n, plant.m
        self.n, self.m, self.np = n, m, sp_plant.np
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", m)
        p = ca.SX.sym("p", max(self.np, 1))
        r = ca.SX.sym("r", m)
        syms = {**{s: x[i] for i, s in enumerate(plant.states)},
                **{s: u[i] for i, s in enumerate(plant.inputs)},
                **{s: p[i] for i, s in enumerate(sp_plant.p)}, TIME: ca.SX(0.0)}
        F = ca.vertcat(*to_casadi(list(sp_plant.rhs), syms))
        Y = ca.vertcat(*to_casadi(list(sp_plant.out), syms))
        w = ca.vertcat(x, u)
        G = ca.vertcat(F, Y - r)
        self._f = ca.Function("eq", [w, p, r], [G, ca.jacobian(G, w)])
        self.w0 = np.concatenate([[float(v) for v in plant.operating_point],
                                  [float(v) for v in plant.operating_input]])
        self._maps: dict = {}

    def _eval(self, W, P, R):
        B = W.shape[0]
        f = self._maps.get(B)
        if f is None:
            f = self._maps[B] = self._f.map(B)
        G, J = f(W.T, P.T, R.T)
        nz = self.n + self.m
        return np.array(G).T.reshape(B, nz), np.array(J).reshape(nz, B, nz).transpose(1, 0, 2)

    def solve(self, P: np.ndarray, r_f, *, iterations: int = 50):
        """``(U (B, m), found (B,))``: the equilibrium inputs at the setpoint ``r_f``."""
        P = np.asarray(P, float).reshape(-1, self.np) if self.np else np.zeros((len(P), 1))
        B = P.shape[0]
        R = np.tile(np.asarray(r_f, float).reshape(1, self.m), (B, 1))
        W = np.tile(self.w0, (B, 1))
        found = np.zeros(B, bool)
        if B == 0:
            return np.zeros((0, self.m)), found
        with np.errstate(all="ignore"):
            for _ in range(iterations):
                G, J = self._eval(W, P, R)
                ok = np.all(np.isfinite(G), axis=1) & np.all(np.isfinite(J), axis=(1, 2))
                step = np.zeros_like(W)
                for i in np.nonzero(ok)[0]:
                    try:
                        step[i] = np.linalg.solve(J[i], G[i])
                    except np.linalg.LinAlgError:
                        ok[i] = False
                W = np.where(ok[:, None], W - step, W)
                small = np.max(np.abs(step), axis=1) <= 1e-12 * (1.0 + np.max(np.abs(W), axis=1))
                found = ok & small & np.all(np.isfinite(W), axis=1)
                if np.all(found | ~ok):
                    break
            G, _ = self._eval(W, P, R)
            scale = 1.0 + np.max(np.abs(W), axis=1)
            found &= np.max(np.abs(G), axis=1) <= 1e-8 * scale
        return W[:, self.n:], found
