"""Uncertainty of the grey-box estimates: Jacobian (Fisher) covariances and identifiability.

The grey-box fit (:mod:`twsbr.sysid.greybox`) has shared parameters ``p``
and one free initial state ``z_s`` per window ``s``. Its Jacobian is block
structured, so the covariance of ``p`` is computed with the initial states
profiled out (a Schur complement of the Gauss-Newton matrix)::

    H_s = J_p,s' J_p,s - J_p,s' J_z,s (J_z,s' J_z,s)^-1 J_z,s' J_p,s
    H   = sum_s H_s

Two covariances come from it:

- the classical ``s^2 H^-1`` (``s^2`` the weighted residual variance), which
  assumes white measurement errors;
- the cluster-robust ("sandwich") ``H^-1 (sum_s g_s g_s') H^-1 S/(S-1)``
  with ``g_s`` the profiled score of window ``s``: it stays honest when the
  errors are correlated within a window (encoder quantization, unmodelled
  dynamics).

The reported standard error is the larger of the two per parameter, and the
95 % interval is ``estimate +/- t std`` clipped to the physical bounds, with
``t`` the 97.5 % quantile of Student's t with ``G - 1`` degrees of freedom
(``G`` clusters), the usual small-sample rule for cluster-robust inference.
A parameter is *identifiable* when the data pin it down: its relative
standard error is below ``rel_tol`` (or, for the dead zone and the Coulomb
torque, whose truth may be zero, its standard error is below an absolute
resolution). Otherwise it is flagged and a warning says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "ParameterEstimate",
    "CovarianceResult",
    "profiled_normal_equations",
    "profiled_covariance",
    "parameter_estimates",
]

Z95 = 1.959963984540054


@dataclass(frozen=True)
class ParameterEstimate:
    """One estimated parameter.

    Attributes
    ----------
    value : float
        Estimate (SI units; dead zone in counts).
    std : float
        Standard error.
    ci95 : tuple of float
        95 % confidence interval (clipped to the physical bounds).
    identifiable : bool
        Whether the data determine the parameter (see module docstring).
    unit : str
    """

    value: float
    std: float
    ci95: tuple
    identifiable: bool
    unit: str = ""

    def to_dict(self) -> dict:
        return {"value": self.value, "std": self.std, "ci95": [self.ci95[0], self.ci95[1]],
                "identifiable": bool(self.identifiable), "unit": self.unit}

    @classmethod
    def from_dict(cls, d: dict) -> "ParameterEstimate":
        return cls(value=float(d["value"]), std=float(d["std"]) if d.get("std") is not None else float("nan"),
                   ci95=tuple(float(x) if x is not None else float("nan") for x in d["ci95"]),
                   identifiable=bool(d["identifiable"]), unit=str(d.get("unit", "")))


@dataclass(frozen=True)
class CovarianceResult:
    """Covariances of the shared parameters.

    Attributes
    ----------
    names : tuple of str
    classical, robust, cov : ndarray, shape (P, P)
        ``s^2 H^-1``, the cluster-robust sandwich, and the one reported
        (``robust`` rescaled per parameter so no variance is below ``classical``).
    sigma2 : float
        Weighted residual variance ``s^2``.
    condition : float
        Condition number of the scaled information matrix ``H``.
    """

    names: tuple
    classical: np.ndarray
    robust: np.ndarray
    cov: np.ndarray
    sigma2: float
    condition: float
    dof: float = float("inf")

    @property
    def z95(self) -> float:
        """Two-sided 95 % quantile: Student's t with the clusters' degrees of freedom."""
        from scipy.stats import t as student_t

        return float(student_t.ppf(0.975, self.dof)) if np.isfinite(self.dof) else Z95

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    def correlation(self) -> np.ndarray:
        s = self.std
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.cov / np.outer(s, s)

    def to_dict(self) -> dict:
        return {"names": list(self.names), "cov": self.cov.tolist(), "classical": self.classical.tolist(),
                "robust": self.robust.tolist(), "sigma2": self.sigma2, "condition": self.condition,
                "dof": self.dof if np.isfinite(self.dof) else None}

    @classmethod
    def from_dict(cls, d: dict) -> "CovarianceResult":
        return cls(names=tuple(d["names"]), classical=np.asarray(d["classical"], dtype=float),
                   robust=np.asarray(d["robust"], dtype=float), cov=np.asarray(d["cov"], dtype=float),
                   sigma2=float(d["sigma2"]), condition=float(d["condition"]),
                   dof=float(d["dof"]) if d.get("dof") is not None else float("inf"))


def profiled_normal_equations(Jp, Jz, r, *, damping: float = 0.0, active=None):
    """Gauss-Newton step of a problem with per-window nuisance states, by Schur complement.

    Parameters
    ----------
    Jp : ndarray, shape (S, n, P)
        Jacobian of the weighted predictions of each window w.r.t. the shared parameters.
    Jz : ndarray, shape (S, n, K)
        Jacobian w.r.t. each window's own initial state.
    r : ndarray, shape (S, n)
        Weighted residuals (measured - predicted).
    damping : float
        Levenberg-Marquardt damping (relative to the diagonals).
    active : ndarray of bool, shape (P,), optional
        Parameters held fixed in this step (at a bound).

    Returns
    -------
    dp : ndarray (P,)
    dz : ndarray (S, K)
    H : ndarray (P, P)
        The (damped) profiled information matrix.
    g_s : ndarray (S, P)
        Profiled score of each window.
    """
    S, n, P = Jp.shape
    K = Jz.shape[2]
    Hzz = np.einsum("snk,snl->skl", Jz, Jz)
    Hpz = np.einsum("snp,snk->spk", Jp, Jz)
    Hpp = np.einsum("snp,snq->pq", Jp, Jp)
    gz = np.einsum("snk,sn->sk", Jz, r)
    gp_s = np.einsum("snp,sn->sp", Jp, r)
    if damping > 0:
        dz_diag = np.einsum("skk->sk", Hzz)
        Hzz = Hzz + damping * np.einsum("sk,kl->skl", dz_diag + 1e-12 * dz_diag.max(), np.eye(K))
        if P:
            Hpp = Hpp + damping * np.diag(np.diag(Hpp) + 1e-12 * np.diag(Hpp).max())
    # Guard windows whose state is not determined (e.g. a channel missing): tiny ridge.
    ridge = 1e-12 * np.maximum(np.einsum("skk->s", Hzz), 1e-300)
    Hzz = Hzz + ridge[:, None, None] * np.eye(K)[None]
    Hzz_inv = np.linalg.inv(Hzz)
    T = np.einsum("spk,skl->spl", Hpz, Hzz_inv)
    H = Hpp - np.einsum("spk,sqk->pq", T, Hpz)
    g_s = gp_s - np.einsum("spk,sk->sp", T, gz)
    g = g_s.sum(axis=0)
    free = np.ones(P, dtype=bool) if active is None else ~np.asarray(active, dtype=bool)
    dp = np.zeros(P)
    if free.any():
        Hf = H[np.ix_(free, free)]
        try:
            dp[free] = np.linalg.solve(Hf, g[free])
        except np.linalg.LinAlgError:
            dp[free] = np.linalg.lstsq(Hf, g[free], rcond=None)[0]
    dz = np.einsum("skl,sl->sk", Hzz_inv, gz - np.einsum("spk,p->sk", Hpz, dp))
    return dp, dz, H, g_s


def profiled_covariance(Jp, Jz, r, names, *, dof: int | None = None, groups=None) -> CovarianceResult:
    """Covariances of the shared parameters at the optimum (see module docstring).

    Parameters
    ----------
    Jp, Jz, r : ndarray
        As in :func:`profiled_normal_equations`, at the converged estimate,
        with the residuals weighted so that their variance is about one.
    names : sequence of str
    dof : int, optional
        Number of residuals minus parameters (default from the shapes).
    groups : ndarray of int (S,), optional
        Cluster of each window for the robust covariance (default: each window
        its own). Consecutive windows grouped into blocks of a few seconds
        keep it honest when errors are correlated across window boundaries.
    """
    S, n, P = Jp.shape
    _, _, H, g_s = profiled_normal_equations(Jp, Jz, r)
    nres = int(np.count_nonzero(r)) if dof is None else None
    if dof is None:
        dof = max(nres - P - S * Jz.shape[2], 1)
    sigma2 = float(np.sum(r * r) / dof)
    d = np.sqrt(np.maximum(np.diag(H), 1e-300))
    Hs = H / np.outer(d, d)
    try:
        Hinv = np.linalg.inv(Hs) / np.outer(d, d)
        ev = np.linalg.eigvalsh(Hs)
        cond = float(ev.max() / max(ev.min(), 1e-300))
    except np.linalg.LinAlgError:
        Hinv = np.linalg.pinv(Hs) / np.outer(d, d)
        cond = float("inf")
    classical = sigma2 * Hinv
    if groups is not None:
        groups = np.asarray(groups)
        uniq, inv = np.unique(groups, return_inverse=True)
        g_b = np.zeros((uniq.size, P))
        np.add.at(g_b, inv, g_s)
    else:
        g_b = g_s
    G = g_b.shape[0]
    g_c = g_b - g_b.mean(axis=0, keepdims=True)
    meat = g_c.T @ g_c * (G / max(G - 1, 1))
    robust = Hinv @ meat @ Hinv
    # Report the larger variance per parameter, keeping the robust correlations.
    sc = np.sqrt(np.maximum(np.diag(classical), 0.0))
    sr = np.sqrt(np.maximum(np.diag(robust), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = robust / np.outer(sr, sr)
    corr = np.nan_to_num(corr, nan=0.0)
    np.fill_diagonal(corr, 1.0)
    s = np.maximum(sc, sr)
    cov = corr * np.outer(s, s)
    return CovarianceResult(names=tuple(names), classical=classical, robust=robust, cov=cov, sigma2=sigma2,
                            condition=cond, dof=float(max(G - 1, 1)))


def parameter_estimates(values: dict, cov: CovarianceResult, *, lower: dict, upper: dict, units: dict,
                        rel_tol: float = 0.25, abs_tol: dict | None = None) -> dict:
    """Table of :class:`ParameterEstimate` for the estimated parameters.

    Parameters
    ----------
    values : dict
        Estimates by name.
    cov : CovarianceResult
    lower, upper : dict
        Physical bounds (intervals are clipped to them).
    units : dict
    rel_tol : float
        A parameter with ``std / |value|`` above this is not identifiable.
    abs_tol : dict, optional
        Absolute resolutions for parameters whose truth may be zero (a
        parameter with ``std`` below its resolution is identifiable even at zero).
    """
    abs_tol = abs_tol or {}
    out = {}
    std = dict(zip(cov.names, cov.std))
    for name in cov.names:
        v = float(values[name])
        s = float(std[name])
        q = cov.z95
        lo = max(v - q * s, lower.get(name, -np.inf))
        hi = min(v + q * s, upper.get(name, np.inf))
        if name in abs_tol:
            ident = s < abs_tol[name]
        else:
            ident = bool(np.isfinite(s) and s < rel_tol * abs(v))
        out[name] = ParameterEstimate(value=v, std=s, ci95=(float(lo), float(hi)), identifiable=bool(ident),
                                      unit=units.get(name, ""))
    return out
