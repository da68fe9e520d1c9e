"""The firmware's fixed-point controller for a whole population, bit for bit.

:class:`FixedFLCBank` runs ``P`` :class:`~twsbr.fuzzy.fixed_point.FixedPointProgram`
side by side on ``P x m`` runs with the integer algorithm of
:class:`twsbr.fuzzy.fixed_point.FixedPointCore` (docs/fixed_point.md):
the same operations, vectorized across programs with per-program
constants and tables. Tests check it against ``FixedPointCore`` bit for bit.

:func:`candidate_program` builds a candidate's program quickly: the table on
the MF-vertex-aligned grid (each vertex interval split ``subdiv`` times),
with values sampled from the exact surface (:mod:`twsbr.tuning.fastfis`)
instead of the compiler's minimax linear program, so a generation's tables
cost milliseconds. The arithmetic is the firmware's; only the table values
differ slightly from what ``twsbr lut`` compiles, which is why the final
controller is verified with the compiled table (:mod:`twsbr.tuning.final`).
"""

from __future__ import annotations

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.fixed_point import (
    ALPHA_BITS,
    OMEGA_LSB_RAD_S,
    SPEED_LSB_M_S,
    THETA_LSB_RAD,
    U_FRAC,
    VF_FRAC,
    FixedPointProgram,
    quantize,
)
from twsbr.fuzzy.lut_grid import ORIGIN_STEP, anchors, origin_breakpoints
from twsbr.fuzzy.lut_table import AXIS_MAX, FRAC_BITS, FRAC_ONE, TABLE_MAX, Axis, Lut
from twsbr.plant.control import Controller, Measurements
from twsbr.tuning.fastfis import surface

__all__ = ["axis_scale", "candidate_lut", "candidate_program", "FixedFLCBank", "measurements_to_int"]


def _refine(anchor: np.ndarray, subdiv: int) -> np.ndarray:
    if subdiv <= 1:
        return anchor
    pts = [anchor[:1]]
    for a, b in zip(anchor[:-1], anchor[1:]):
        pts.append(a + np.round((b - a) * np.arange(1, subdiv + 1) / subdiv).astype(np.int64))
    return np.unique(np.concatenate(pts))


def _value_shift(bound: float) -> int:
    if bound > TABLE_MAX:
        raise ParameterError(f"the fuzzy term reaches {bound:.0f} counts; the table holds at most {TABLE_MAX}")
    k = U_FRAC
    while k > 0 and bound * 2**k > TABLE_MAX:
        k -= 1
    return k


def axis_scale(var, *, limit: int = AXIS_MAX) -> float:
    """:func:`twsbr.fuzzy.lut_grid.axis_scale`, vectorized over the candidate scales (same result).

    The largest integer scale in ``[a0 / 2, a0]`` (``a0 = limit / max|x|``)
    that puts every MF vertex on an integer, else ``floor(a0)``.
    """
    top = max(abs(var.lo), abs(var.hi))
    a0 = limit / top
    verts = var.vertices()
    if a0 < 2:
        return a0
    scales = np.arange(int(np.floor(a0)), int(np.ceil(a0 / 2)) - 1, -1, dtype=float)
    q = scales[:, None] * verts[None, :]
    ok = np.all(np.abs(q - np.round(q)) <= 1e-7 * np.maximum(1.0, scales)[:, None], axis=1)
    hit = np.flatnonzero(ok)
    return float(scales[hit[0]]) if hit.size else float(np.floor(a0))


def candidate_lut(desc, *, subdiv: int = 4, origin_step: float = ORIGIN_STEP) -> Lut:
    """A vertex-aligned table of ``desc``'s fuzzy term, values sampled from the exact surface.

    Parameters
    ----------
    desc : ControllerDescription
    subdiv : int
        Pieces per MF-vertex interval.
    origin_step : float
        The origin refinement's target [counts], as in :func:`twsbr.fuzzy.lut.compile_lut`.
    """
    fis = desc.fis
    ve, vd = fis.inputs
    se, sd = axis_scale(ve), axis_scale(vd)
    gain = desc.Ku * desc.full_scale
    # The compiler's origin refinement (twsbr.fuzzy.lut_grid.origin_breakpoints), on the sampled surface.
    be = origin_breakpoints(_refine(anchors(ve, se), subdiv), lambda q: gain * surface(fis, q / se, 0.0 * q),
                            step=origin_step)
    bd = origin_breakpoints(_refine(anchors(vd, sd), subdiv), lambda q: gain * surface(fis, 0.0 * q, q / sd),
                            step=origin_step)
    if fis.kind == "mamdani":
        bound = max(abs(fis.output.lo), abs(fis.output.hi))
    elif fis.defuzz == "wtaver":
        bound = max(abs(v) for v in fis.output.values)
    else:
        bound = sum(abs(v) for v in fis.output.values)
    k = _value_shift(desc.Ku * desc.full_scale * bound)
    lsb = 2.0**-k
    E, D = np.meshgrid(be / se, bd / sd, indexing="ij")
    vals = gain * surface(fis, E, D)
    table = np.clip(np.floor(vals / lsb + 0.5), -TABLE_MAX, TABLE_MAX).astype(np.int64)
    return Lut(e=Axis(ve.name, se, tuple(int(v) for v in be)), d=Axis(vd.name, sd, tuple(int(v) for v in bd)),
               table=table, value_shift=k, grid="aligned-sampled")


def candidate_program(desc, *, subdiv: int = 4, origin_step: float = ORIGIN_STEP) -> FixedPointProgram:
    """The fixed-point program of ``desc`` around :func:`candidate_lut`."""
    return FixedPointProgram.from_description(desc, candidate_lut(desc, subdiv=subdiv, origin_step=origin_step))


def measurements_to_int(meas: Measurements):
    """The int16 inputs of the C core: tilt, bias-corrected gyro rate, wheel speed."""
    return (quantize(meas.theta, THETA_LSB_RAD), quantize(meas.omega, OMEGA_LSB_RAD_S),
            quantize(meas.speed, SPEED_LSB_M_S))


def _col(values) -> np.ndarray:
    return np.asarray(values, dtype=np.int64).reshape(-1, 1)


def _rs(x: np.ndarray, sh: np.ndarray) -> np.ndarray:
    """Per-row ``(x + 2**(sh-1)) >> sh`` (unchanged where ``sh == 0``)."""
    half = np.where(sh > 0, np.left_shift(1, np.maximum(sh - 1, 0)), 0)
    return (x + half) >> sh


_ROW_OFFSET = 1 << 17  # > the span of any axis (|q| <= 16384)


class _Axes:
    """Per-program axis arrays, padded: breakpoints (P, K), reciprocals (P, K-1), shifts (P, 1).

    The segment search is one ``searchsorted`` over all programs: row ``r``'s
    breakpoints are offset by ``r * 2**17``, which keeps the concatenation sorted.
    """

    def __init__(self, axes):
        K = max(a.n for a in axes)
        P = len(axes)
        self.n = _col([a.n for a in axes])
        self.lo = _col([a.lo for a in axes])
        self.hi = _col([a.hi for a in axes])
        self.rsh = _col([a.rsh for a in axes])
        self.bp = np.zeros((P, K), dtype=np.int64)
        self.rcp = np.zeros((P, K - 1), dtype=np.int64)
        for r, a in enumerate(axes):
            self.bp[r, :a.n] = a.bp
            self.bp[r, a.n:] = a.bp[-1]
            self.rcp[r, :a.n - 1] = a.rcp
        self.K = K
        self.offset = (np.arange(P, dtype=np.int64) * _ROW_OFFSET)[:, None]
        self.sorted = (self.bp + self.offset).ravel()
        self.rows = (np.arange(P) * K)[:, None]
        self.rows_rcp = (np.arange(P) * (K - 1))[:, None]
        self.rnd = np.where(self.rsh > 0, np.left_shift(1, np.maximum(self.rsh - 1, 0)), 0)

    def fraction(self, q: np.ndarray):
        i = np.searchsorted(self.sorted, q + self.offset, side="right") - 1 - self.rows
        np.minimum(i, self.n - 2, out=i)
        np.maximum(i, 0, out=i)
        d = q - self.bp.ravel()[i + self.rows]
        f = (d * self.rcp.ravel()[i + self.rows_rcp] + self.rnd) >> self.rsh
        np.minimum(f, FRAC_ONE, out=f)
        return i, f


class FixedFLCBank(Controller):
    """``P`` fixed-point programs on ``P x m`` runs (batch element ``b = p m + j``).

    Parameters
    ----------
    programs : sequence of FixedPointProgram
        Gyro ``de`` only (the firmware default).
    """

    def __init__(self, programs):
        programs = list(programs)
        if not programs:
            raise ParameterError("a fixed-point bank needs at least one program")
        for pr in programs:
            if pr.de_source != "gyro":
                raise ParameterError("the population fixed-point bank supports de_source='gyro' only")
        self.programs = programs
        self.P = len(programs)
        g = lambda name: _col([getattr(pr, name) for pr in programs])  # noqa: E731
        for name in ("kp_m", "kp_sh", "kd_m", "kd_sh", "ki_m", "ki_sh", "i_max", "ui_max", "alpha_v", "kv_m",
                     "kv_sh", "kx_m", "kx_sh", "p_max", "uv_max"):
            setattr(self, name, g(name))
        self.conditional = np.array([pr.conditional for pr in programs]).reshape(-1, 1)
        self.has_i = self.ki_m != 0
        self.has_v = (self.kv_m != 0) | (self.kx_m != 0)
        luts = [pr.lut for pr in programs]
        self.ax_e = _Axes([lu.e for lu in luts])
        self.ax_d = _Axes([lu.d for lu in luts])
        self.vshift = _col([U_FRAC - lu.value_shift for lu in luts])
        T = max(lu.e.n * lu.d.n for lu in luts)
        self.table = np.zeros((self.P, T), dtype=np.int64)
        for r, lu in enumerate(luts):
            self.table[r, :lu.e.n * lu.d.n] = lu.table_flat
        self.nd = _col([lu.d.n for lu in luts])
        self.t_rows = (np.arange(self.P) * T)[:, None]

    @classmethod
    def from_descriptions(cls, descs, *, subdiv: int = 4) -> "FixedFLCBank":
        """A bank of :func:`candidate_program` of each description."""
        return cls([candidate_program(d, subdiv=subdiv) for d in descs])

    def reset(self, batch: int) -> None:
        if batch % self.P:
            raise ParameterError(f"batch of {batch} is not a multiple of {self.P} programs")
        m = batch // self.P
        self.m = m
        z = np.zeros((self.P, m), dtype=np.int64)
        self.integ, self.sat, self.vf, self.pos = z.copy(), z.copy(), z.copy(), z.copy()

    def fuzzy_term(self, th: np.ndarray, om: np.ndarray) -> np.ndarray:
        """The table term on int16 tilt and rate, shape (P, m), in ``1 / 2**U_FRAC`` counts."""
        # Input scaling and saturation.
        qe = np.clip(_rs(th * self.kp_m, self.kp_sh), self.ax_e.lo, self.ax_e.hi)
        qd = np.clip(_rs(om * self.kd_m, self.kd_sh), self.ax_d.lo, self.ax_d.hi)
        # Table lookup (docs/fixed_point.md).
        ie, fe = self.ax_e.fraction(qe)
        jd, fd = self.ax_d.fraction(qd)
        k = ie * self.nd + jd + self.t_rows
        t = self.table.ravel()
        a, b = t[k], t[k + 1]
        c, dd = t[k + self.nd], t[k + self.nd + 1]
        half = FRAC_ONE >> 1
        r0 = a + (((b - a) * fd + half) >> FRAC_BITS)
        r1 = c + (((dd - c) * fd + half) >> FRAC_BITS)
        return (r0 + (((r1 - r0) * fe + half) >> FRAC_BITS)) << self.vshift

    def speed_term(self, sp: np.ndarray) -> np.ndarray:
        """One tick of the wheel-speed path on int16 speed, shape (P, m), in ``1 / 2**U_FRAC`` counts."""
        diff = (sp << VF_FRAC) - self.vf
        vf = self.vf + ((self.alpha_v * diff + (1 << (ALPHA_BITS - 1))) >> ALPHA_BITS)
        pos = np.clip(self.pos + sp, -self.p_max, self.p_max)
        self.vf = np.where(self.has_v, vf, self.vf)
        self.pos = np.where(self.has_v, pos, self.pos)
        uv = np.clip(_rs(self.vf * self.kv_m, self.kv_sh) + _rs(self.pos * self.kx_m, self.kx_sh),
                     -self.uv_max, self.uv_max)
        return np.where(self.has_v, uv, 0)

    def step_int(self, th: np.ndarray, om: np.ndarray, sp: np.ndarray) -> np.ndarray:
        """One tick on int16 inputs of shape (P, m); returns the PWM command (P, m) int64."""
        uf = self.fuzzy_term(th, om)
        # Integral with anti-windup.
        nxt = np.clip(self.integ + th, -self.i_max, self.i_max)
        skip = self.conditional & (((self.sat > 0) & (th > 0)) | ((self.sat < 0) & (th < 0)))
        self.integ = np.where(self.has_i & ~skip, nxt, self.integ)
        ui = np.where(self.has_i, np.clip(_rs(self.integ * self.ki_m, self.ki_sh), -self.ui_max, self.ui_max), 0)
        uv = self.speed_term(sp)
        s = uf + ui + uv
        ur = (s + (1 << (U_FRAC - 1))) >> U_FRAC
        self.sat = np.where(ur > 255, 1, np.where(ur < -255, -1, 0))
        return np.clip(ur, -255, 255)

    def step(self, meas: Measurements) -> np.ndarray:
        th, om, sp = (q.reshape(self.P, self.m) for q in measurements_to_int(meas))
        return self.step_int(th, om, sp).reshape(-1).astype(float)
