"""Black-box linear model by predictor-based subspace identification (PBSID).

Closed-loop data make the input correlated with past noise, which biases
open-loop subspace methods and output-error fits. PBSID is consistent in
closed loop because it estimates the *predictor* (innovations form)::

    x_{k+1} = A x_k + B u_k + K e_k,    y_k = C x_k + e_k

whose dynamics ``A - K C`` are stable even when the plant is not:

1. a VARX (ARX on the stacked past ``z = [u; y]``) over a past window ``p``
   is fitted by least squares, ``y_k = sum_i Xi_i z_{k-i} + e_k`` (no direct
   feedthrough: the command at tick k is computed after ``y_k`` is sampled);
2. its Markov parameters ``Xi_i = C (A - K C)^{i-1} [B, K]`` form the
   extended observability-times-controllability matrix, whose weighted SVD
   gives the state sequence of order ``n``;
3. ``C`` and then ``A, B, K`` follow by least squares on the states.

The order is chosen by the k-step-ahead fit on held-out data
(:mod:`twsbr.sysid.validation`). Signals are used relative to each
segment's mean (inputs and outputs), so a robot hung upside down
(theta ~ pi) works too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twsbr.errors import IdentificationError

__all__ = ["BlackBoxModel", "PBSID", "predict_kstep", "one_step_residuals"]


@dataclass(frozen=True)
class BlackBoxModel:
    """A discrete-time innovations-form linear model.

    Attributes
    ----------
    A, B, C, D, K : ndarray
        Shapes (n, n), (n, 1), (ny, n), (ny, 1), (n, ny); ``D`` is zero.
    dt : float
        Sample period [s].
    outputs : tuple of str
        Output names (canonical columns, SI units).
    u_mean : float
        Input operating point subtracted before fitting [counts] (per-segment
        means are used when fitting; this is their weighted average).
    y_mean : ndarray (ny,)
        Output operating point.
    past : int
        VARX past window.
    fit : dict
        Validation fits of the chosen order (NRMSE %).
    orders : dict
        Mean validation fit of each candidate order.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    K: np.ndarray
    dt: float
    outputs: tuple
    u_mean: float = 0.0
    y_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    past: int = 0
    fit: dict = field(default_factory=dict)
    orders: dict = field(default_factory=dict)

    @property
    def order(self) -> int:
        return int(self.A.shape[0])

    @property
    def poles(self) -> np.ndarray:
        """Discrete poles (eigenvalues of A)."""
        return np.linalg.eigvals(self.A)

    @property
    def continuous_poles(self) -> np.ndarray:
        """Continuous-time equivalents ``log(z) / dt`` [1/s]."""
        z = self.poles.astype(complex)
        return np.log(z) / self.dt

    def frequency_response(self, freqs) -> np.ndarray:
        """Response ``C (zI - A)^-1 B`` at ``freqs`` [Hz]; shape (F, ny), complex."""
        freqs = np.asarray(freqs, dtype=float)
        n = self.order
        out = np.empty((freqs.size, self.C.shape[0]), dtype=complex)
        for i, f in enumerate(freqs):
            z = np.exp(2j * np.pi * f * self.dt)
            out[i] = (self.C @ np.linalg.solve(z * np.eye(n) - self.A, self.B)).ravel()
        return out

    def with_fit(self, fit: dict, orders: dict) -> "BlackBoxModel":
        return BlackBoxModel(self.A, self.B, self.C, self.D, self.K, self.dt, self.outputs, self.u_mean,
                             self.y_mean, self.past, dict(fit), dict(orders))

    def to_dict(self) -> dict:
        return {"order": self.order, "dt": self.dt, "outputs": list(self.outputs), "input": "u [PWM counts]",
                "A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
                "K": self.K.tolist(), "u_mean": self.u_mean, "y_mean": np.asarray(self.y_mean).tolist(),
                "past": self.past,
                "poles": [[float(z.real), float(z.imag)] for z in self.poles],
                "fit": dict(self.fit), "orders": {str(k): v for k, v in self.orders.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "BlackBoxModel":
        A = np.asarray(d["A"], dtype=float).reshape(int(d["order"]), int(d["order"]))
        ny = len(d["outputs"])
        return cls(A=A, B=np.asarray(d["B"], dtype=float).reshape(-1, 1),
                   C=np.asarray(d["C"], dtype=float).reshape(ny, -1),
                   D=np.asarray(d["D"], dtype=float).reshape(ny, 1),
                   K=np.asarray(d["K"], dtype=float).reshape(A.shape[0], ny), dt=float(d["dt"]),
                   outputs=tuple(d["outputs"]), u_mean=float(d.get("u_mean", 0.0)),
                   y_mean=np.asarray(d.get("y_mean", np.zeros(ny)), dtype=float), past=int(d.get("past", 0)),
                   fit=dict(d.get("fit", {})), orders={int(k): v for k, v in d.get("orders", {}).items()})


def _center(segments):
    """Per-segment mean removal; returns centred segments and the weighted means."""
    out, us, ys, ns = [], [], [], []
    for u, y in segments:
        mu, my = float(np.mean(u)), np.mean(y, axis=0)
        out.append((u - mu, y - my))
        us.append(mu), ys.append(my), ns.append(len(u))
    w = np.asarray(ns, dtype=float) / max(sum(ns), 1)
    return out, float(np.dot(w, us)), np.average(np.asarray(ys), axis=0, weights=w)


def _past_matrix(u, y, p):
    """Rows k = p..N-1 of the stacked past [z_{k-1}; ...; z_{k-p}], z = [u; y]."""
    z = np.column_stack([u, y])
    N, nz = z.shape
    rows = N - p
    Z = np.empty((rows, p * nz))
    for i in range(1, p + 1):
        Z[:, (i - 1) * nz:i * nz] = z[p - i:N - i]
    return Z


class PBSID:
    """Predictor-based subspace identification.

    Parameters
    ----------
    past : int
        VARX past window (samples).
    ridge : float
        Relative Tikhonov regularisation of the VARX fit.
    """

    def __init__(self, *, past: int = 20, ridge: float = 1e-8):
        self.past = int(past)
        self.ridge = ridge

    def fit(self, segments, orders, *, dt: float, outputs) -> dict:
        """Models of each order from centred segments.

        Parameters
        ----------
        segments : list of (u (N,), y (N, ny))
            Uniformly sampled continuous segments.
        orders : sequence of int
            Candidate state dimensions.
        dt : float
        outputs : sequence of str

        Returns
        -------
        dict of int -> BlackBoxModel
        """
        p = self.past
        segs, u_mean, y_mean = _center(segments)
        segs = [(u, y) for u, y in segs if len(u) > 2 * p + 2]
        if not segs:
            raise IdentificationError(f"the segments are too short for a black-box model (need > {2 * p + 2} "
                                      "samples each)")
        ny = segs[0][1].shape[1]
        nz = 1 + ny
        Zs = [_past_matrix(u, y, p) for u, y in segs]
        Ys = [y[p:] for _, y in segs]
        Z = np.vstack(Zs)
        Y = np.vstack(Ys)
        # Scale columns for conditioning.
        sc = np.std(Z, axis=0)
        sc[sc == 0] = 1.0
        Zn = Z / sc
        G = Zn.T @ Zn
        G += self.ridge * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
        Theta = np.linalg.solve(G, Zn.T @ Y).T / sc  # (ny, p*nz)
        Xi = [Theta[:, i * nz:(i + 1) * nz] for i in range(p)]
        # Gamma_f * K_p with truncation (block row i: Xi_{i+1..p}, then zeros).
        f = p
        GK = np.zeros((f * ny, p * nz))
        for i in range(f):
            for j in range(p - i):
                GK[i * ny:(i + 1) * ny, j * nz:(j + 1) * nz] = Xi[i + j]
        # Weighted SVD: GK (Z'Z)^{1/2}.
        Gz = Z.T @ Z / Z.shape[0]
        Gz += 1e-12 * np.trace(Gz) / Gz.shape[0] * np.eye(Gz.shape[0])
        Lz = np.linalg.cholesky(Gz)
        U, s, _ = np.linalg.svd(GK @ Lz, full_matrices=False)
        models = {}
        for n in orders:
            n = int(n)
            if n < 1 or n > min(len(s), f * ny):
                continue
            T = (U[:, :n] / np.sqrt(np.maximum(s[:n], 1e-300))).T @ GK  # state = T z_past
            Xs = [Zk @ T.T for Zk in Zs]  # (rows, n)
            X = np.vstack(Xs)
            C = np.linalg.lstsq(X, Y, rcond=None)[0].T
            E = [yk - xk @ C.T for yk, xk in zip(Ys, Xs)]
            rows_now, rows_next = [], []
            for (u, _), xk, ek in zip(segs, Xs, E):
                uk = u[p:]
                rows_now.append(np.column_stack([xk[:-1], uk[:-1], ek[:-1]]))
                rows_next.append(xk[1:])
            Rn = np.vstack(rows_now)
            Xn = np.vstack(rows_next)
            M = np.linalg.lstsq(Rn, Xn, rcond=None)[0].T
            A = M[:, :n]
            B = M[:, n:n + 1]
            K = M[:, n + 1:]
            models[n] = BlackBoxModel(A=A, B=B, C=C, D=np.zeros((ny, 1)), K=K, dt=dt, outputs=tuple(outputs),
                                      u_mean=u_mean, y_mean=y_mean, past=p)
        if not models:
            raise IdentificationError("no black-box model order could be fitted")
        return models


def _predictor_states(model: BlackBoxModel, u, y):
    """One-step predicted states x_{k|k-1} (N, n) of the innovations form on centred data."""
    A, B, C, K = model.A, model.B[:, 0], model.C, model.K
    Ak = A - K @ C
    N = len(u)
    n = model.order
    X = np.empty((N, n))
    x = np.zeros(n)
    for k in range(N):
        X[k] = x
        x = Ak @ x + B * u[k] + K @ y[k]
    return X


def predict_kstep(model: BlackBoxModel, u, y, horizons, *, burn: int | None = None) -> dict:
    """k-step-ahead predictions of centred data.

    Parameters
    ----------
    model : BlackBoxModel
    u : ndarray (N,)
    y : ndarray (N, ny)
        Centred (segment mean removed) input and outputs.
    horizons : sequence of int
    burn : int, optional
        Initial samples skipped while the predictor state converges (default ``past``).

    Returns
    -------
    dict of int -> (idx (M,), yhat (M, ny))
        Predictions of ``y[idx]`` made ``k`` samples earlier.
    """
    X = _predictor_states(model, u, y)
    burn = model.past if burn is None else burn
    N = len(u)
    out = {}
    for k in horizons:
        starts = np.arange(burn, N - k + 1)
        if starts.size == 0:
            continue
        x = X[starts].T  # x_{s|s-1}, predict y_{s+k-1}
        for j in range(k - 1):
            x = model.A @ x + model.B @ u[starts + j][None, :]
        out[int(k)] = (starts + k - 1, (model.C @ x).T)
    return out


def one_step_residuals(model: BlackBoxModel, u, y, *, burn: int | None = None) -> np.ndarray:
    """Innovations ``y_k - C x_{k|k-1}`` (N - burn, ny) on centred data."""
    X = _predictor_states(model, u, y)
    burn = model.past if burn is None else burn
    return (y - X @ model.C.T)[burn:]
