"""Initial estimate: constrained least squares on the equations of motion.

With the known masses (``m, M, R, Jw``) the two Lagrange equations of
:mod:`twsbr.plant.dynamics` are linear in

    beta = [a12 = m l, a22 = m l^2 + Jc, mu0, mu1, Ku, coulomb]

once the dead zone is fixed::

    a11 vdot + a12 (cos(th) wdot - sin(th) w^2) + 2 mu0 v + 2 mu1 ad / R
        - Ku ueff / R + coulomb tanh(ad / eps) / R = 0
    a12 (cos(th) vdot - g sin(th)) + a22 wdot - 2 mu1 ad + Ku ueff - coulomb tanh(ad / eps) = 0

(``ad = v/R - w``). The states and their derivatives come from
:func:`twsbr.sysid.measurements.reconstruct_states`; every regressor column
is then low-pass filtered with the same zero-phase filter (a linear filter
keeps the equations exact while removing the noise the differentiation
amplified). The fit is a small convex problem (cvxpy): friction and the motor
gain are non-negative, and the inertias are physically consistent,
``Jc = a22 - a12^2 / m >= 0`` (a second-order cone). The dead zone is found
by a grid search over the convex fits.

This estimate is biased by the filtering and the reconstructed tilt; it is
the starting point of the grey-box prediction-error fit
(:mod:`twsbr.sysid.greybox`), not the answer.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from twsbr.errors import IdentificationError
from twsbr.plant.actuator import effective_pwm
from twsbr.plant.dynamics import COULOMB_EPS
from twsbr.plant.params import RobotParams
from twsbr.sysid.measurements import reconstruct_states, smooth

__all__ = ["InitialEstimate", "EquationErrorLS", "regressors"]

_BETA = ("a12", "a22", "mu0", "mu1", "Ku", "coulomb")


@dataclass(frozen=True)
class InitialEstimate:
    """Result of :class:`EquationErrorLS`.

    Attributes
    ----------
    params : dict
        ``l, Jc, Ku, mu0, mu1, dead, coulomb`` (SI units, dead in counts).
    dead_grid : tuple of (float, float)
        (dead zone, weighted cost) pairs of the grid search.
    states : tuple of dict
        The reconstructed states of each segment (see ``reconstruct_states``).
    """

    params: dict
    dead_grid: tuple = ()
    states: tuple = field(default=(), repr=False, compare=False)

    def to_dict(self) -> dict:
        return {"params": dict(self.params), "dead_grid": [list(x) for x in self.dead_grid]}

    @classmethod
    def from_dict(cls, d: dict) -> "InitialEstimate":
        return cls(params=dict(d["params"]), dead_grid=tuple(tuple(x) for x in d.get("dead_grid", ())))


def regressors(st: dict, u: np.ndarray, dead: float, known: RobotParams):
    """Regressor columns of the two equations at each sample.

    Returns
    -------
    A1, A2 : ndarray, shape (N, 6)
        Columns for ``beta`` (see module docstring).
    b1, b2 : ndarray, shape (N,)
        Known parts moved to the right-hand side.
    """
    R, g = known.R, known.g
    a11 = known.a11
    th, w, v, ad = st["theta"], st["omega"], st["v"], st["alpha_dot"]
    vd, wd = st["vdot"], st["omegadot"]
    ue = effective_pwm(u, dead)
    # The torque over [t_k, t_k+1) is u_k; derivatives at t_k are central: average.
    ue = 0.5 * (ue + np.concatenate([ue[:1], ue[:-1]]))
    s, c = np.sin(th), np.cos(th)
    tc = np.tanh(ad / COULOMB_EPS)
    z = np.zeros_like(th)
    A1 = np.stack([c * wd - s * w * w, z, 2 * v, 2 * ad / R, -ue / R, tc / R], axis=1)
    b1 = -a11 * vd
    A2 = np.stack([c * vd - g * s, wd, z, -2 * ad, ue, -tc], axis=1)
    b2 = z
    return A1, b1, A2, b2


class EquationErrorLS:
    """Constrained least squares on the equations of motion with filtered regressors.

    Parameters
    ----------
    known : RobotParams
        Supplies the known ``m, M, R, Jw, g`` (and the values of fixed parameters).
    fixed : sequence of str
        Parameters among ``l, Jc, Ku, mu0, mu1, dead, coulomb`` held at ``known``'s values.
    cutoff : float
        Low-pass cutoff of the regressor filter [Hz].
    dead_max : float
        Largest dead zone searched [counts].
    """

    def __init__(self, known: RobotParams, *, fixed=(), cutoff: float = 6.0, dead_max: float = 40.0):
        self.known = known
        self.fixed = tuple(fixed)
        self.cutoff = cutoff
        self.dead_max = dead_max

    # -- helpers ------------------------------------------------------------
    def _prepare(self, states, obs_list):
        """Filtered regressors, with the dead-zone-dependent column kept per segment."""
        parts = []
        for st, ob in zip(states, obs_list):
            A1, b1, A2, b2 = regressors(st, ob.u, 0.0, self.known)
            k = max(int(0.25 / ob.dt), 1)  # drop the filter's edge transients
            sl = slice(k, -k if ob.n > 4 * k else None)
            filt = lambda a: smooth(a, ob.dt, self.cutoff)[sl]
            A = np.vstack([np.stack([filt(A1[:, j]) for j in range(6)], axis=1),
                           np.stack([filt(A2[:, j]) for j in range(6)], axis=1)])
            b = np.concatenate([filt(b1), filt(b2)])
            parts.append((A, b, ob, sl))
        return parts

    def _columns(self, parts, dead):
        R = self.known.R
        blocks1, blocks2, rhs1, rhs2 = [], [], [], []
        for A, b, ob, sl in parts:
            ue = effective_pwm(ob.u, dead)
            ue = 0.5 * (ue + np.concatenate([ue[:1], ue[:-1]]))
            uf = smooth(ue, ob.dt, self.cutoff)[sl]
            A = A.copy()
            n = uf.shape[0]
            A[:n, 4] = -uf / R
            A[n:, 4] = uf
            blocks1.append(A[:n]), blocks2.append(A[n:]), rhs1.append(b[:n]), rhs2.append(b[n:])
        return np.concatenate(blocks1), np.concatenate(rhs1), np.concatenate(blocks2), np.concatenate(rhs2)

    def _fixed_beta(self):
        k = self.known
        vals = {"a12": k.m * k.l, "a22": k.a22, "mu0": k.mu0, "mu1": k.mu1, "Ku": k.Ku, "coulomb": k.coulomb}
        fixed = set()
        if "l" in self.fixed:
            fixed.add("a12")
        if "l" in self.fixed and "Jc" in self.fixed:
            fixed.add("a22")
        for name in ("mu0", "mu1", "Ku", "coulomb"):
            if name in self.fixed:
                fixed.add(name)
        return vals, fixed

    def _problem(self):
        """The convex problem, built once; data enter as cvxpy Parameters (DPP, no recompilation)."""
        vals, fixed = self._fixed_beta()
        free = [i for i, nm in enumerate(_BETA) if nm not in fixed]
        scale = np.array([1e-2, 1e-3, 1e-1, 1e-2, 2e-3, 2e-3])
        th = cp.Variable(len(free))
        Rp = cp.Parameter((len(free), len(free)))
        cpar = cp.Parameter(len(free))
        full = {}
        for j, i in enumerate(free):
            full[_BETA[i]] = scale[i] * th[j]
        for nm in fixed:
            full[nm] = vals[nm]
        cons = []
        m = self.known.m
        for nm in ("mu0", "mu1", "coulomb"):
            if nm not in fixed:
                cons.append(full[nm] >= 0)
        if "Ku" not in fixed:
            cons.append(full["Ku"] >= 1e-7)
        if "a12" not in fixed:
            cons.append(full["a12"] >= 0)
        if "a22" not in fixed:
            if "a12" in fixed:
                cons.append(full["a22"] >= vals["a12"] ** 2 / m)
            else:
                j = free.index(0)
                cons.append(cp.quad_over_lin(th[j], m / scale[0] ** 2) <= full["a22"])
        prob = cp.Problem(cp.Minimize(cp.sum_squares(Rp @ th - cpar)), cons)
        return prob, th, Rp, cpar, free, scale, vals, fixed

    def _solve(self, A, b, w1, w2, n1, problem):
        """Weighted, constrained solve; returns (beta (6,), cost)."""
        prob, th, Rp, cpar, free, scale, vals, fixed = problem
        W = np.concatenate([np.full(n1, w1), np.full(A.shape[0] - n1, w2)])
        Aw = A * W[:, None] * scale[None, :]
        bw = b * W
        for i, nm in enumerate(_BETA):
            if nm in fixed:
                bw = bw - Aw[:, i] * vals[nm] / scale[i]
        Af = Aw[:, free]
        # Reduce to a small triangular system (the fit only needs A'A and A'b).
        G = Af.T @ Af
        h = Af.T @ bw
        d = np.sqrt(np.maximum(np.diag(G), 1e-300))
        try:
            Lc = np.linalg.cholesky(G / np.outer(d, d) + 1e-12 * np.eye(len(free))) * d[:, None]
        except np.linalg.LinAlgError:
            raise IdentificationError("the equations of motion are not excited by this log (singular "
                                      "regressors); inject excitation with `twsbr log --excite ...`") from None
        c = np.linalg.solve(Lc, h)
        resid0 = float(bw @ bw - c @ c)
        norm = max(float(np.abs(Lc).max()), 1e-300)
        Rp.value = Lc.T / norm
        cpar.value = c / norm
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                prob.solve(solver=cp.CLARABEL)
            except cp.SolverError:
                prob.solve(solver=cp.SCS)
        if th.value is None:
            raise IdentificationError("the least-squares initial estimate failed (solver status "
                                      f"{prob.status}); the log may not excite the robot enough")
        beta = np.array([vals[nm] for nm in _BETA], dtype=float)
        for j, i in enumerate(free):
            beta[i] = scale[i] * th.value[j]
        return beta, float(prob.value) * norm**2 + resid0

    # -- public -------------------------------------------------------------
    def fit(self, obs_list, *, imu_height: float, gyro_bias: float = 0.0, accel_offset: float = 0.0,
            filter_weight: float = 0.98) -> InitialEstimate:
        """Estimate the parameters from a list of :class:`Observations`.

        Parameters
        ----------
        obs_list : list of Observations
        imu_height, gyro_bias, accel_offset, filter_weight : float
            Sensor nuisance values used to reconstruct the states [m, rad/s, g, -].
        """
        if not obs_list:
            raise IdentificationError("no usable segment to identify from")
        states = [reconstruct_states(o, self.known, imu_height=imu_height, gyro_bias=gyro_bias,
                                     accel_offset=accel_offset, filter_weight=filter_weight) for o in obs_list]
        if "dead" in self.fixed:
            grid = [self.known.dead]
        else:
            umax = max(float(np.max(np.abs(o.u))) for o in obs_list)
            grid = list(np.arange(0.0, min(self.dead_max, max(umax - 5.0, 0.0)) + 1e-9, 2.0)) or [0.0]

        parts = self._prepare(states, obs_list)
        problem = self._problem()

        def evaluate(dead, w1=None, w2=None):
            A1, b1, A2, b2 = self._columns(parts, dead)
            A = np.vstack([A1, A2])
            b = np.concatenate([b1, b2])
            if w1 is None:
                w1 = 1.0 / max(float(np.std(b1)), 1e-12)
                w2 = w1 * self.known.R
            return self._solve(A, b, w1, w2, A1.shape[0], problem), (A1, b1, A2, b2)

        # Weights from a first fit at a typical dead zone, then the grid.
        (beta0, _), (A1, b1, A2, b2) = evaluate(grid[len(grid) // 4] if len(grid) > 1 else grid[0])
        e1 = A1 @ beta0 - b1
        e2 = A2 @ beta0 - b2
        w1 = 1.0 / max(float(np.std(e1)), 1e-12)
        w2 = 1.0 / max(float(np.std(e2)), 1e-12)
        # Grid: unconstrained least squares ranks the dead zones (fast); the convex,
        # constrained fit then runs around the best ones.
        ranked = []
        for d in grid:
            A1, b1, A2, b2 = self._columns(parts, d)
            A = np.vstack([A1 * w1, A2 * w2])
            b = np.concatenate([b1 * w1, b2 * w2])
            res = np.linalg.lstsq(A, b, rcond=None)[1]
            ranked.append((float(res[0]) if res.size else float(np.sum((A @ np.linalg.lstsq(A, b, rcond=None)[0]
                                                                        - b) ** 2)), float(d)))
        ranked.sort()
        costs = []
        for _, d in ranked[:3]:
            (beta, cost), _ = evaluate(d, w1, w2)
            costs.append((float(d), cost, beta))
        best = min(range(len(costs)), key=lambda i: costs[i][1])
        if len(grid) > 1:
            d0 = costs[best][0]
            for d in np.arange(max(d0 - 1.5, 0.0), d0 + 1.51, 0.5):
                if any(abs(d - c[0]) < 1e-9 for c in costs):
                    continue
                (beta, cost), _ = evaluate(float(d), w1, w2)
                costs.append((float(d), cost, beta))
            best = min(range(len(costs)), key=lambda i: costs[i][1])
        dead, _, beta = costs[best]
        m = self.known.m
        a12, a22, mu0, mu1, ku, coul = beta
        params = {"l": a12 / m, "Jc": max(a22 - a12 * a12 / m, 0.0), "Ku": ku, "mu0": mu0, "mu1": mu1,
                  "dead": dead, "coulomb": coul}
        for name in self.fixed:
            params[name] = getattr(self.known, name)
        grid_out = tuple(sorted((c[0], c[1]) for c in costs))
        return InitialEstimate(params=params, dead_grid=grid_out, states=tuple(states))
