"""The fixed-point controller: constants, ``lut.json`` and the bit-exact reference.

This module *is* the reference for docs/fixed_point.md: the firmware's C
``twsbr_control_step`` must return exactly what :meth:`FixedPointCore.step`
returns, for every input sequence. All arithmetic here is on int64 numpy
arrays and uses only operations whose C counterparts are exact on the
stated ranges: +, -, *, comparisons, and arithmetic right shifts (floor
division by a power of two; avr-gcc and gcc shift negative signed integers
arithmetically). There is no division and no C truncation anywhere.

LSBs of the C interface::

    theta  int16, TWSBR_THETA_LSB_RAD   = 1e-4 rad
    omega  int16, TWSBR_OMEGA_LSB_RAD_S = pi / (180 * 131) rad/s  (the raw MPU-6050
                                          gyro LSB at +-250 deg/s: pass the bias-corrected reading)
    speed  int16, TWSBR_SPEED_LSB_M_S   = 1e-3 m/s (wheel-centre speed over the last tick, unfiltered)
    return int16 PWM command in [-255, 255]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from twsbr.errors import FileFormatError, ParameterError
from twsbr.files import read_json, write_json
from twsbr.fuzzy.description import PWM_LIMIT, ControllerDescription
from twsbr.fuzzy.lut_table import Lut, lookup

__all__ = [
    "THETA_LSB_RAD",
    "OMEGA_LSB_RAD_S",
    "SPEED_LSB_M_S",
    "U_FRAC",
    "VF_FRAC",
    "ALPHA_BITS",
    "fixed_multiplier",
    "quantize",
    "FixedPointProgram",
    "FixedPointCore",
    "save_program",
    "load_program",
    "reference_vectors",
]

#: Tilt LSB [rad].
THETA_LSB_RAD = 1e-4
#: Gyro-rate LSB [rad/s]: the MPU-6050 at +-250 deg/s (131 LSB per deg/s).
OMEGA_LSB_RAD_S = math.pi / (180.0 * 131.0)
#: Wheel-centre speed LSB [m/s].
SPEED_LSB_M_S = 1e-3
#: Fraction bits of the output accumulator (u in counts * 2**U_FRAC).
U_FRAC = 8
#: Fraction bits of the filter states (speed and de low-passes).
VF_FRAC = 4
#: Fraction bits of the low-pass coefficients (alpha in 1..256 / 256).
ALPHA_BITS = 8
_I16_MIN, _I16_MAX = -32768, 32767
_I32_MAX = 2**31 - 1
_ACC_MAX = _I32_MAX - 32768  # accumulators stay below this so "acc + int16" never overflows


def fixed_multiplier(c: float, *, mbits: int = 15, operand_max: int = 32768, product_bits: int = 31,
                     max_shift: int = 30, what: str = "gain") -> tuple[int, int]:
    """Integer multiplier and shift with ``M / 2**SH ~= c``, as precise as the ranges allow.

    Picks the largest ``SH <= max_shift`` with ``|M| = |round(c 2**SH)| <= 2**mbits - 1``
    and ``operand_max |M| + 2**(SH-1) < 2**product_bits``.

    Returns
    -------
    (M, SH) : (int, int)
        ``(0, 0)`` for ``c == 0``.

    Raises
    ------
    ParameterError
        If ``c`` is too large to represent.
    """
    if not math.isfinite(c):
        raise ParameterError(f"{what}: not finite")
    if c == 0:
        return 0, 0
    mmax = (1 << mbits) - 1
    best = None
    for sh in range(0, max_shift + 1):
        m = int(math.floor(abs(c) * 2**sh + 0.5))
        if m > mmax or operand_max * m + (1 << (sh - 1) if sh else 0) >= 2**product_bits:
            break
        best = (m if c > 0 else -m, sh)
    if best is None or best[0] == 0:
        if best is None:
            raise ParameterError(f"{what} = {c:g} per LSB is too large for the fixed-point arithmetic")
        raise ParameterError(f"{what} = {c:g} per LSB is too small to represent (rounds to 0)")
    return best


def _alpha_q(alpha: float) -> int:
    return int(min(max(math.floor(alpha * (1 << ALPHA_BITS) + 0.5), 1), 1 << ALPHA_BITS))


def quantize(x: Any, lsb: float) -> np.ndarray:
    """Round ``x / lsb`` half up and saturate to int16 (how floats enter the C core)."""
    q = np.floor(np.asarray(x, dtype=float) / lsb + 0.5)
    return np.clip(np.nan_to_num(q, nan=0.0), _I16_MIN, _I16_MAX).astype(np.int64)


@dataclass(frozen=True)
class FixedPointProgram:
    """Everything ``twsbr_control_step`` needs: the table and the integer constants.

    Build with :meth:`from_description`; saved as ``lut.json``
    (``twsbr.lut`` file). The names in :meth:`c_constants` are the C macro
    names of docs/fixed_point.md.
    """

    lut: Lut
    rate: float
    kp_m: int
    kp_sh: int
    kd_m: int
    kd_sh: int
    de_source: str
    dth_m: int
    dth_sh: int
    alpha_d: int
    ki_m: int
    ki_sh: int
    i_max: int
    ui_max: int
    conditional: bool
    alpha_v: int
    kv_m: int
    kv_sh: int
    kx_m: int
    kx_sh: int
    p_max: int
    uv_max: int
    controller: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.de_source not in ("gyro", "difference"):
            raise ParameterError(f"de_source must be gyro or difference, got {self.de_source!r}")
        for name in ("kp_sh", "kd_sh", "dth_sh", "ki_sh", "kv_sh", "kx_sh"):
            v = int(getattr(self, name))
            if not 0 <= v <= 62:
                raise ParameterError(f"{name} out of range: {v}")
        for name, lo, hi in (("alpha_d", 1, 256), ("alpha_v", 1, 256), ("i_max", 0, _ACC_MAX),
                             ("p_max", 0, _ACC_MAX), ("ui_max", 0, 255 << U_FRAC), ("uv_max", 0, 255 << U_FRAC),
                             ("kp_m", -32767, 32767), ("kd_m", -32767, 32767), ("dth_m", -16383, 16383),
                             ("ki_m", -32767, 32767), ("kv_m", -2047, 2047), ("kx_m", -32767, 32767)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or not lo <= int(v) <= hi:
                raise ParameterError(f"fixed-point constant {name} = {v!r} outside [{lo}, {hi}]")
            object.__setattr__(self, name, int(v))
        if self.lut.value_shift > U_FRAC:
            raise ParameterError("table value_shift exceeds the accumulator fraction bits")
        object.__setattr__(self, "conditional", bool(self.conditional))
        object.__setattr__(self, "rate", float(self.rate))

    # -- construction ---------------------------------------------------------
    @classmethod
    def from_description(cls, desc: ControllerDescription, lut: Lut) -> "FixedPointProgram":
        """Integer constants for ``desc`` around a compiled table of its FIS."""
        ve, vd = desc.fis.inputs
        if abs(lut.e.lo - ve.lo * lut.e.scale) > 0.5 or abs(lut.e.hi - ve.hi * lut.e.scale) > 0.5 or \
                abs(lut.d.lo - vd.lo * lut.d.scale) > 0.5 or abs(lut.d.hi - vd.hi * lut.d.scale) > 0.5:
            raise ParameterError("the table's axes do not span the controller's input universes")
        dt = desc.dt
        S = desc.full_scale
        kp = fixed_multiplier(desc.Kp / S * THETA_LSB_RAD * lut.e.scale, what="Kp") if desc.Kp else (0, 0)
        kd = fixed_multiplier(desc.Kd / S * OMEGA_LSB_RAD_S * lut.d.scale, what="Kd") if desc.Kd else (0, 0)
        dth = fixed_multiplier(THETA_LSB_RAD / (dt * OMEGA_LSB_RAD_S), mbits=14, operand_max=65536,
                               what="theta difference")
        alpha_d = _alpha_q(dt / (desc.de_tau + dt))
        ui_max = int(round(desc.integral_limit * (1 << U_FRAC)))
        if desc.Ki > 0:
            ki = fixed_multiplier(desc.Ki * dt * THETA_LSB_RAD * (1 << U_FRAC), operand_max=2**31,
                                  product_bits=62, max_shift=62, what="Ki")
            i_max = min((ui_max << ki[1]) // abs(ki[0]), _ACC_MAX)
        else:
            ki, i_max = (0, 0), 0
        sp = desc.speed
        uv_max = int(round(sp.limit * (1 << U_FRAC)))
        alpha_v = _alpha_q(sp.alpha(dt))
        kv = fixed_multiplier(sp.Kv * SPEED_LSB_M_S * (1 << U_FRAC) / (1 << VF_FRAC), mbits=11,
                              operand_max=(32768 << VF_FRAC), what="Kv") if sp.Kv else (0, 0)
        if sp.Kx:
            kx = fixed_multiplier(sp.Kx * SPEED_LSB_M_S * dt * (1 << U_FRAC), operand_max=2**31, product_bits=62,
                                  max_shift=62, what="Kx")
            p_max = min((uv_max << kx[1]) // abs(kx[0]), _ACC_MAX)
        else:
            kx, p_max = (0, 0), 0
        return cls(lut=lut, rate=desc.rate, kp_m=kp[0], kp_sh=kp[1], kd_m=kd[0], kd_sh=kd[1],
                   de_source=desc.de_source, dth_m=dth[0], dth_sh=dth[1], alpha_d=alpha_d, ki_m=ki[0], ki_sh=ki[1],
                   i_max=i_max, ui_max=ui_max, conditional=desc.anti_windup == "conditional", alpha_v=alpha_v,
                   kv_m=kv[0], kv_sh=kv[1], kx_m=kx[0], kx_sh=kx[1], p_max=p_max, uv_max=uv_max,
                   controller=desc.to_dict())

    # -- views ------------------------------------------------------------------
    def effective_gains(self) -> dict:
        """The gains the integers implement, in the description's units (for checking rounding)."""
        dt = 1.0 / self.rate
        e, d = self.lut.e, self.lut.d
        S = float(self.controller.get("full_scale", PWM_LIMIT)) if self.controller else PWM_LIMIT
        return {
            "Kp": self.kp_m / 2**self.kp_sh * S / (THETA_LSB_RAD * e.scale),
            "Kd": self.kd_m / 2**self.kd_sh * S / (OMEGA_LSB_RAD_S * d.scale),
            "Ki": self.ki_m / 2**self.ki_sh / (dt * THETA_LSB_RAD * (1 << U_FRAC)),
            "Kv": self.kv_m / 2**self.kv_sh * (1 << VF_FRAC) / (SPEED_LSB_M_S * (1 << U_FRAC)),
            "Kx": self.kx_m / 2**self.kx_sh / (SPEED_LSB_M_S * dt * (1 << U_FRAC)),
            "alpha_speed": self.alpha_v / (1 << ALPHA_BITS),
            "alpha_de": self.alpha_d / (1 << ALPHA_BITS),
        }

    def c_constants(self) -> dict:
        """The scalar constants under their C macro names (docs/fixed_point.md)."""
        e, d = self.lut.e, self.lut.d
        return {
            "TWSBR_RATE_HZ": self.rate,
            "TWSBR_DE_SOURCE": 0 if self.de_source == "gyro" else 1,
            "TWSBR_KP_M": self.kp_m, "TWSBR_KP_SH": self.kp_sh,
            "TWSBR_KD_M": self.kd_m, "TWSBR_KD_SH": self.kd_sh,
            "TWSBR_DTH_M": self.dth_m, "TWSBR_DTH_SH": self.dth_sh, "TWSBR_ALPHA_D": self.alpha_d,
            "TWSBR_E_N": e.n, "TWSBR_E_LO": e.lo, "TWSBR_E_HI": e.hi, "TWSBR_E_RSH": e.rsh,
            "TWSBR_D_N": d.n, "TWSBR_D_LO": d.lo, "TWSBR_D_HI": d.hi, "TWSBR_D_RSH": d.rsh,
            "TWSBR_VALUE_SHIFT": self.lut.value_shift, "TWSBR_U_FRAC": U_FRAC, "TWSBR_VF_FRAC": VF_FRAC,
            "TWSBR_KI_M": self.ki_m, "TWSBR_KI_SH": self.ki_sh, "TWSBR_I_MAX": self.i_max,
            "TWSBR_UI_MAX": self.ui_max, "TWSBR_AW_CONDITIONAL": int(self.conditional),
            "TWSBR_ALPHA_V": self.alpha_v, "TWSBR_KV_M": self.kv_m, "TWSBR_KV_SH": self.kv_sh,
            "TWSBR_KX_M": self.kx_m, "TWSBR_KX_SH": self.kx_sh, "TWSBR_P_MAX": self.p_max,
            "TWSBR_UV_MAX": self.uv_max, "TWSBR_PWM_MAX": 255,
        }

    def c_arrays(self) -> dict:
        """The PROGMEM arrays under their C names: breakpoints, reciprocals, table (row-major)."""
        return {"twsbr_bp_e": list(self.lut.e.bp), "twsbr_rcp_e": list(self.lut.e.rcp),
                "twsbr_bp_d": list(self.lut.d.bp), "twsbr_rcp_d": list(self.lut.d.rcp),
                "twsbr_table": [v for row in self.lut.table for v in row]}

    # -- files --------------------------------------------------------------------
    def to_dict(self) -> dict:
        scal = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("lut", "controller")}
        return {
            "lsb": {"TWSBR_THETA_LSB_RAD": THETA_LSB_RAD, "TWSBR_OMEGA_LSB_RAD_S": OMEGA_LSB_RAD_S,
                    "TWSBR_SPEED_LSB_M_S": SPEED_LSB_M_S},
            "constants": scal,
            "c_constants": self.c_constants(),
            "lut": self.lut.to_dict(),
            "effective_gains": self.effective_gains(),
            "controller": self.controller,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FixedPointProgram":
        try:
            lsb = d["lsb"]
            for name, val in (("TWSBR_THETA_LSB_RAD", THETA_LSB_RAD), ("TWSBR_OMEGA_LSB_RAD_S", OMEGA_LSB_RAD_S),
                              ("TWSBR_SPEED_LSB_M_S", SPEED_LSB_M_S)):
                if not math.isclose(float(lsb[name]), val, rel_tol=1e-12):
                    raise FileFormatError(f"lookup-table file uses {name} = {lsb[name]}, this twsbr uses {val}")
            return cls(lut=Lut.from_dict(d["lut"]), controller=dict(d.get("controller", {})), **d["constants"])
        except (KeyError, TypeError) as exc:
            raise FileFormatError(f"lookup-table file: malformed ({exc})") from None

    def core(self) -> "FixedPointCore":
        """A fresh bit-exact core running this program."""
        return FixedPointCore(self)


def save_program(path, program: FixedPointProgram) -> None:
    """Write ``lut.json`` (``twsbr.lut``) atomically."""
    write_json(path, "twsbr.lut", program.to_dict())


def load_program(path) -> FixedPointProgram:
    """Read ``lut.json`` (``twsbr.lut``)."""
    doc = read_json(path, "twsbr.lut")
    try:
        return FixedPointProgram.from_dict(doc)
    except (FileFormatError, ParameterError) as exc:
        raise type(exc)(f"{path}: {exc}") from None


def _rs(x: np.ndarray, sh: int) -> np.ndarray:
    """Round half up and shift: ``(x + 2**(sh-1)) >> sh`` (``x`` unchanged for ``sh == 0``)."""
    if sh == 0:
        return x
    return (x + (1 << (sh - 1))) >> sh


def _sat(x: np.ndarray, lo: int, hi: int) -> np.ndarray:
    return np.minimum(np.maximum(x, lo), hi)


class FixedPointCore:
    """Bit-exact model of ``twsbr_control_step`` / ``twsbr_control_reset``, vectorized.

    Parameters
    ----------
    program : FixedPointProgram
    check : bool
        Raise if an intermediate leaves the C type's range (int32 where the
        spec says int32); for tests.
    """

    def __init__(self, program: FixedPointProgram, *, check: bool = False):
        self.program = program
        self.check = bool(check)
        self.reset(1)

    def reset(self, batch: int = 1) -> None:
        """``twsbr_control_reset()`` for ``batch`` independent controllers."""
        z = np.zeros(int(batch), dtype=np.int64)
        self.integ = z.copy()      # int32 I
        self.sat = z.copy()        # int8  previous saturation (-1, 0, +1)
        self.vf = z.copy()         # int32 speed low-pass, speed LSB * 2**VF_FRAC
        self.pos = z.copy()        # int32 position, speed LSB * ticks
        self.th_prev = z.copy()    # int16 previous theta
        self.df = z.copy()         # int32 de low-pass, omega LSB * 2**VF_FRAC
        self.first = np.ones(int(batch), dtype=bool)

    def _c32(self, x: np.ndarray, what: str) -> np.ndarray:
        if self.check and (np.any(x > _I32_MAX) or np.any(x < -_I32_MAX - 1)):
            raise OverflowError(f"int32 overflow in {what}")
        return x

    def step(self, theta: Any, omega: Any, speed: Any) -> np.ndarray:
        """One tick: int16 ``theta``, ``omega``, ``speed`` -> int16 PWM in [-255, 255].

        Parameters
        ----------
        theta, omega, speed : array_like of int, shape (B,)
            In TWSBR_THETA_LSB_RAD, TWSBR_OMEGA_LSB_RAD_S, TWSBR_SPEED_LSB_M_S.

        Returns
        -------
        ndarray of int64, shape (B,)
        """
        pr = self.program
        th = np.asarray(theta, dtype=np.int64).reshape(-1)
        om = np.asarray(omega, dtype=np.int64).reshape(-1)
        sp = np.asarray(speed, dtype=np.int64).reshape(-1)
        if th.shape != self.integ.shape or om.shape != th.shape or sp.shape != th.shape:
            raise ParameterError(f"inputs must have shape ({self.integ.size},)")
        for a, n in ((th, "theta"), (om, "omega"), (sp, "speed")):
            if np.any(a < _I16_MIN) or np.any(a > _I16_MAX):
                raise ParameterError(f"{n} outside int16")
        # 1. de
        if pr.de_source == "difference":
            self.th_prev = np.where(self.first, th, self.th_prev)
            dth = th - self.th_prev
            raw = _sat(_rs(self._c32(dth * pr.dth_m, "dth"), pr.dth_sh), _I16_MIN, _I16_MAX)
            diff = self._c32(raw * (1 << VF_FRAC) - self.df, "de filter")
            self.df = self.df + ((pr.alpha_d * diff + (1 << (ALPHA_BITS - 1))) >> ALPHA_BITS)
            d = _sat((self.df + (1 << (VF_FRAC - 1))) >> VF_FRAC, _I16_MIN, _I16_MAX)
            self.th_prev = th
        else:
            d = om
        self.first[:] = False
        # 2. input scaling and saturation
        lut = pr.lut
        qe = _sat(_rs(self._c32(th * pr.kp_m, "Kp"), pr.kp_sh), lut.e.lo, lut.e.hi)
        qd = _sat(_rs(self._c32(d * pr.kd_m, "Kd"), pr.kd_sh), lut.d.lo, lut.d.hi)
        # 3. table
        uf = lookup(lut, qe, qd) * (1 << (U_FRAC - lut.value_shift))
        # 4. integral with anti-windup
        if pr.ki_m != 0:
            if pr.conditional:
                skip = ((self.sat > 0) & (th > 0)) | ((self.sat < 0) & (th < 0))
                self.integ = np.where(skip, self.integ, _sat(self.integ + th, -pr.i_max, pr.i_max))
            else:
                self.integ = _sat(self.integ + th, -pr.i_max, pr.i_max)
            ui = _sat(_rs(self.integ * pr.ki_m, pr.ki_sh), -pr.ui_max, pr.ui_max)
        else:
            ui = np.zeros_like(th)
        # 5. wheel-speed path
        if pr.kv_m != 0 or pr.kx_m != 0:
            diff = sp * (1 << VF_FRAC) - self.vf
            self.vf = self.vf + ((pr.alpha_v * diff + (1 << (ALPHA_BITS - 1))) >> ALPHA_BITS)
            self.pos = _sat(self.pos + sp, -pr.p_max, pr.p_max)
            uv = _rs(self._c32(self.vf * pr.kv_m, "Kv"), pr.kv_sh) + _rs(self.pos * pr.kx_m, pr.kx_sh)
            uv = _sat(uv, -pr.uv_max, pr.uv_max)
        else:
            uv = np.zeros_like(th)
        # 6. sum, round, saturate
        s = self._c32(uf + ui + uv, "sum")
        ur = (s + (1 << (U_FRAC - 1))) >> U_FRAC
        u = _sat(ur, -255, 255)
        self.sat = np.where(ur > 255, 1, np.where(ur < -255, -1, 0))
        return u


def reference_vectors(program: FixedPointProgram, *, ticks: int = 2000, batch: int = 4, seed: int = 0) -> dict:
    """Input sequences and the bit-exact outputs, for testing a C implementation.

    Each of the ``batch`` columns is one run from ``twsbr_control_reset()``:
    random walks of theta, omega and speed with occasional jumps to
    large and extreme int16 values (saturating every path).

    Returns
    -------
    dict
        ``theta``, ``omega``, ``speed``, ``u``: int64 arrays of shape (ticks, batch).
    """
    rng = np.random.default_rng(seed)
    shape = (int(ticks), int(batch))

    def walk(step, span):
        x = np.cumsum(rng.normal(0.0, step, shape), axis=0)
        x = span * np.tanh(x / span)
        jump = rng.random(shape) < 0.01
        x = np.where(jump, rng.integers(_I16_MIN, _I16_MAX + 1, shape), x)
        return np.clip(np.round(x), _I16_MIN, _I16_MAX).astype(np.int64)

    th = walk(40.0, 3000.0)
    om = walk(400.0, 20000.0)
    sp = walk(20.0, 2000.0)
    core = FixedPointCore(program, check=True)
    core.reset(batch)
    u = np.empty(shape, dtype=np.int64)
    for k in range(shape[0]):
        u[k] = core.step(th[k], om[k], sp[k])
    return {"theta": th, "omega": om, "speed": sp, "u": u}
