"""Excitation signals added to the controller output: PRBS, multisine, chirp.

One spec string, shared by ``twsbr log --excite``, ``twsbr excite`` and the
firmware (through the SET_EXCITATION frame), describes a signal completely::

    prbs:amp=40,hold=4,seed=1,order=10
    multisine:amp=40,fmin=0.1,fmax=15,period=10
    chirp:amp=40,fmin=0.1,fmax=15,period=20
    none

Amplitudes are PWM counts; ``hold`` is control ticks per PRBS bit, ``period``
is seconds (rounded to whole control ticks), frequencies are Hz (rounded to
0.01 Hz, the resolution of the frame). The generators below are the
reference the firmware reproduces; ``docs/protocol.md`` gives the exact
LFSR (bit-exact) and the multisine/chirp formulas.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from twsbr.errors import ParameterError
from twsbr.datasets.protocol import ExcitationFields

__all__ = [
    "KINDS",
    "LFSR_TAPS",
    "ExcitationSpec",
    "ExcitationReport",
    "parse_excitation",
    "lfsr_bits",
    "prbs",
    "multisine",
    "schroeder_phases",
    "multisine_tones",
    "chirp",
    "analyze_excitation",
]

#: Kind name -> code in the SET_EXCITATION frame.
KINDS = {"none": 0, "prbs": 1, "multisine": 2, "chirp": 3}

#: Galois (right-shift) LFSR tap masks of maximal length for orders 2..16.
LFSR_TAPS = {
    2: 0x0003, 3: 0x0006, 4: 0x000C, 5: 0x0014, 6: 0x0030, 7: 0x0060, 8: 0x00B8, 9: 0x0110,
    10: 0x0240, 11: 0x0500, 12: 0x0E08, 13: 0x1C80, 14: 0x3802, 15: 0x6000, 16: 0xB400,
}

_DEFAULTS = {
    "none": {},
    "prbs": {"amp": 40.0, "hold": 4, "seed": 1, "order": 10},
    "multisine": {"amp": 40.0, "fmin": 0.1, "fmax": 15.0, "period": 10.0},
    "chirp": {"amp": 40.0, "fmin": 0.1, "fmax": 15.0, "period": 20.0},
}
_INT_KEYS = {"hold", "seed", "order"}


@dataclass(frozen=True)
class ExcitationSpec:
    """A complete excitation description (see the module docstring).

    Attributes
    ----------
    kind : str
        ``none``, ``prbs``, ``multisine`` or ``chirp``.
    amp : float
        Amplitude [PWM counts] (peak for all kinds), 0..255, whole counts.
    hold : int
        PRBS: control ticks per bit.
    seed : int
        PRBS: LFSR seed (0..65535; the state starts at ``seed & (2^order - 1)``, or 1 if that is 0).
    order : int
        PRBS: LFSR order (2..16); the sequence repeats every ``hold * (2^order - 1)`` ticks.
    fmin, fmax : float
        Multisine band / chirp start and end frequency [Hz].
    period : float
        Multisine period / chirp sweep duration [s].
    """

    kind: str = "none"
    amp: float = 0.0
    hold: int = 1
    seed: int = 1
    order: int = 10
    fmin: float = 0.0
    fmax: float = 0.0
    period: float = 0.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ParameterError(f"unknown excitation kind {self.kind!r}; expected one of {', '.join(KINDS)}")
        if not 0 <= self.amp <= 255 or float(self.amp) != round(self.amp):
            raise ParameterError(f"excitation amp must be a whole number of PWM counts in [0, 255], got {self.amp}")
        if self.kind == "prbs":
            if self.order not in LFSR_TAPS:
                raise ParameterError(f"PRBS order must be in 2..16, got {self.order}")
            if not 1 <= self.hold <= 255:
                raise ParameterError(f"PRBS hold must be in 1..255 ticks, got {self.hold}")
            if not 0 <= self.seed <= 0xFFFF:
                raise ParameterError(f"PRBS seed must be in 0..65535, got {self.seed}")
        if self.kind in ("multisine", "chirp"):
            if not 0 <= self.fmin < self.fmax:
                raise ParameterError(f"need 0 <= fmin < fmax, got fmin={self.fmin}, fmax={self.fmax}")
            if self.fmax > 655.35:
                raise ParameterError(f"fmax must be <= 655.35 Hz, got {self.fmax}")
            if self.period <= 0:
                raise ParameterError(f"period must be > 0 s, got {self.period}")

    # -- conversions --------------------------------------------------------
    def to_string(self) -> str:
        """The canonical spec string (parses back to the same spec)."""
        if self.kind == "none":
            return "none"
        if self.kind == "prbs":
            return f"prbs:amp={self.amp:g},hold={self.hold},seed={self.seed},order={self.order}"
        return f"{self.kind}:amp={self.amp:g},fmin={self.fmin:g},fmax={self.fmax:g},period={self.period:g}"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ExcitationSpec":
        return cls(**data)

    def to_fields(self, rate: float) -> ExcitationFields:
        """The SET_EXCITATION block for a device looping at ``rate`` Hz."""
        kind = KINDS[self.kind]
        if self.kind == "none":
            return ExcitationFields()
        if self.kind == "prbs":
            return ExcitationFields(kind=kind, order=self.order, hold=self.hold, amp=int(self.amp),
                                    seed=self.seed)
        n = self.period_ticks(rate)
        if not 2 <= n <= 0xFFFF:
            raise ParameterError(f"period {self.period} s at {rate} Hz is {n} ticks; must be 2..65535")
        return ExcitationFields(kind=kind, amp=int(self.amp), f_lo=int(round(self.fmin * 100)),
                                f_hi=int(round(self.fmax * 100)), period=n)

    @classmethod
    def from_fields(cls, f: ExcitationFields, rate: float) -> "ExcitationSpec":
        """Inverse of :meth:`to_fields`."""
        names = {v: k for k, v in KINDS.items()}
        if f.kind not in names:
            raise ParameterError(f"unknown excitation kind code {f.kind}")
        kind = names[f.kind]
        if kind == "none":
            return cls()
        if kind == "prbs":
            return cls(kind=kind, amp=float(f.amp), hold=f.hold, seed=f.seed, order=f.order)
        return cls(kind=kind, amp=float(f.amp), fmin=f.f_lo / 100.0, fmax=f.f_hi / 100.0,
                   period=f.period / float(rate))

    def period_ticks(self, rate: float) -> int:
        """Length of one period of the signal [control ticks] (0 for ``none``)."""
        if self.kind == "none":
            return 0
        if self.kind == "prbs":
            return self.hold * ((1 << self.order) - 1)
        return int(round(self.period * rate))

    def quantized(self, rate: float) -> "ExcitationSpec":
        """The spec as the device will run it (frequencies to 0.01 Hz, period to ticks)."""
        return ExcitationSpec.from_fields(self.to_fields(rate), rate)

    # -- signal -------------------------------------------------------------
    def generate(self, n: int, rate: float) -> np.ndarray:
        """The first ``n`` ticks of the excitation [PWM counts], int64, shape (n,).

        Tick 0 is the first control tick after START. The result is what the
        device applies (after quantising the spec to the frame's resolution).
        """
        q = self.quantized(rate)
        if q.kind == "none" or n <= 0:
            return np.zeros(max(int(n), 0), dtype=np.int64)
        if q.kind == "prbs":
            return prbs(n, amp=int(q.amp), order=q.order, seed=q.seed, hold=q.hold)
        f = q.to_fields(rate)
        if q.kind == "multisine":
            one = multisine(f.period, rate=rate, amp=int(q.amp), fmin=f.f_lo / 100.0, fmax=f.f_hi / 100.0)
        else:
            one = chirp(f.period, rate=rate, amp=int(q.amp), fmin=f.f_lo / 100.0, fmax=f.f_hi / 100.0)
        return np.resize(one, int(n))

    def band(self, rate: float) -> tuple[float, float]:
        """The frequency band [Hz] the excitation is meant to cover."""
        if self.kind == "prbs":
            n = self.period_ticks(rate)
            return (rate / n, 0.4 * rate / self.hold)
        if self.kind in ("multisine", "chirp"):
            return (max(self.fmin, 1.0 / self.period), self.fmax)
        return (0.0, 0.0)


def parse_excitation(text: str | None) -> ExcitationSpec:
    """Parse a spec string such as ``"prbs:amp=40,hold=4,seed=1"`` (missing keys take defaults).

    Raises
    ------
    ParameterError
        On an unknown kind or key, or a value out of range.
    """
    if text is None or not str(text).strip():
        return ExcitationSpec()
    text = str(text).strip()
    kind, _, rest = text.partition(":")
    kind = kind.strip().lower()
    if kind not in _DEFAULTS:
        raise ParameterError(f"unknown excitation {kind!r} in {text!r}; expected prbs, multisine, chirp or none")
    values: dict = dict(_DEFAULTS[kind])
    for part in rest.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise ParameterError(f"expected KEY=VALUE in excitation {text!r}, got {part!r}")
        key, value = (s.strip() for s in part.split("=", 1))
        if key not in _DEFAULTS[kind]:
            raise ParameterError(
                f"unknown key {key!r} for {kind} excitation; expected {', '.join(_DEFAULTS[kind]) or 'none'}")
        try:
            num = float(value)
        except ValueError:
            raise ParameterError(f"excitation {key}={value!r} is not a number") from None
        if key in _INT_KEYS:
            if num != int(num):
                raise ParameterError(f"excitation {key} must be an integer, got {value}")
            num = int(num)
        values[key] = num
    return ExcitationSpec(kind=kind, **values)


# ---------------------------------------------------------------------------
# Generators
# ---------------------------------------------------------------------------


def lfsr_bits(count: int, *, order: int = 10, seed: int = 1) -> np.ndarray:
    """``count`` output bits of the Galois LFSR of ``docs/protocol.md``, uint8 (0/1).

    Each step: ``bit = s & 1; s >>= 1; if bit: s ^= LFSR_TAPS[order]``; the
    state starts at ``seed & (2^order - 1)`` (1 if that is 0).
    """
    taps = LFSR_TAPS.get(order)
    if taps is None:
        raise ParameterError(f"PRBS order must be in 2..16, got {order}")
    period = (1 << order) - 1
    s = seed & period or 1
    m = min(int(count), period)
    bits = np.empty(m, dtype=np.uint8)
    for i in range(m):
        b = s & 1
        s >>= 1
        if b:
            s ^= taps
        bits[i] = b
    return np.resize(bits, int(count)) if count > period else bits


def prbs(n: int, *, amp: int = 40, order: int = 10, seed: int = 1, hold: int = 1) -> np.ndarray:
    """PRBS excitation: ``+amp`` for bit 1, ``-amp`` for bit 0, each bit held ``hold`` ticks; int64 (n,)."""
    nbits = -(-int(n) // hold)
    bits = lfsr_bits(nbits, order=order, seed=seed).astype(np.int64)
    return np.repeat(2 * bits - 1, hold)[: int(n)] * int(amp)


def multisine_tones(n: int, *, rate: float, fmin: float, fmax: float) -> np.ndarray:
    """Harmonic indices k (tones at ``k * rate / n`` Hz) with ``fmin <= f <= fmax``, ``1 <= k < n/2``."""
    k_lo = max(1, math.ceil(fmin * n / rate - 1e-9))
    k_hi = min(math.floor(fmax * n / rate + 1e-9), (n - 1) // 2)
    return np.arange(k_lo, k_hi + 1, dtype=np.int64)


def schroeder_phases(count: int) -> np.ndarray:
    """Schroeder phases ``phi_j = -pi j (j - 1) / K`` for ``j = 1..K`` [rad], shape (K,)."""
    j = np.arange(1, count + 1, dtype=float)
    return -math.pi * j * (j - 1) / count


def multisine(n: int, *, rate: float, amp: int = 40, fmin: float = 0.1, fmax: float = 15.0,
              normalized: bool = False) -> np.ndarray:
    """One period (``n`` ticks) of the Schroeder-phase multisine.

    ``w[i] = sum_j cos(2 pi k_j i / n + phi_j)`` over the tones of
    :func:`multisine_tones`; the result is ``round(amp * w / max|w|)``.

    Returns
    -------
    ndarray, shape (n,)
        int64 PWM counts, or the float waveform ``w / max|w|`` with ``normalized=True``.
    """
    k = multisine_tones(n, rate=rate, fmin=fmin, fmax=fmax)
    if k.size == 0:
        raise ParameterError(f"no multisine tone between {fmin} and {fmax} Hz with a period of {n} ticks at "
                             f"{rate} Hz (resolution {rate / n:.4g} Hz)")
    spec = np.zeros(n // 2 + 1, dtype=complex)
    spec[k] = np.exp(1j * schroeder_phases(k.size)) * (n / 2.0)
    w = np.fft.irfft(spec, n)
    w = w / np.max(np.abs(w))
    if normalized:
        return w
    return np.rint(amp * w).astype(np.int64)


def chirp(n: int, *, rate: float, amp: int = 40, fmin: float = 0.1, fmax: float = 15.0) -> np.ndarray:
    """One sweep (``n`` ticks) of the linear chirp ``round(amp sin(2 pi (f0 t + (f1-f0) t^2 / (2T))))``; int64."""
    t = np.arange(int(n)) / float(rate)
    big_t = n / float(rate)
    phase = 2 * math.pi * (fmin * t + (fmax - fmin) * t * t / (2 * big_t))
    return np.rint(amp * np.sin(phase)).astype(np.int64)


# ---------------------------------------------------------------------------
# Analysis
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ExcitationReport:
    """Properties of an excitation over one period.

    Attributes
    ----------
    spec : str
        Canonical spec string.
    rate : float
        Control loop rate [Hz].
    period_ticks : int
        Samples in one period.
    peak, rms : float
        Peak and RMS amplitude [PWM counts].
    crest_factor : float
        peak / rms (1 for a PRBS, ~1.4-2 for a Schroeder multisine).
    band : tuple of float
        Band analysed [Hz].
    coverage : float
        Fraction of the frequency bins (resolution 1/period) in the band whose
        power is within 10 dB of the band's strongest bin.
    band_power_fraction : float
        Fraction of the signal power (without DC) inside the band.
    tones : int
        Number of excited frequency bins in the band (power above the -10 dB level).
    """

    spec: str
    rate: float
    period_ticks: int
    peak: float
    rms: float
    crest_factor: float
    band: tuple
    coverage: float
    band_power_fraction: float
    tones: int

    def to_dict(self) -> dict:
        d = asdict(self)
        d["band"] = list(self.band)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "ExcitationReport":
        data = dict(data)
        data["band"] = tuple(data["band"])
        return cls(**data)


def analyze_excitation(spec: ExcitationSpec, *, rate: float = 200.0,
                       band: tuple[float, float] | None = None):
    """Crest factor, spectrum and band coverage of one period of ``spec``.

    Returns
    -------
    report : ExcitationReport
    signal : ndarray, shape (N,)
        One period [PWM counts].
    freqs, power : ndarray, shape (N // 2 + 1,)
        Frequencies [Hz] and power per bin [counts^2] (one-sided periodogram).
    """
    if spec.kind == "none":
        raise ParameterError("nothing to analyse for excitation 'none'")
    n = spec.period_ticks(rate)
    if n < 4:
        raise ParameterError(f"period of {n} ticks is too short to analyse")
    x = spec.generate(n, rate).astype(float)
    lo, hi = band if band is not None else spec.band(rate)
    spec_c = np.fft.rfft(x) / n
    power = np.abs(spec_c) ** 2
    power[1:] *= 2.0
    if n % 2 == 0:
        power[-1] /= 2.0
    freqs = np.fft.rfftfreq(n, 1.0 / rate)
    inband = (freqs >= lo - 1e-9) & (freqs <= hi + 1e-9) & (freqs > 0)
    total = float(power[1:].sum())
    if inband.any() and total > 0:
        pin = power[inband]
        level = pin.max() / 10.0
        excited = pin >= level
        coverage = float(excited.mean())
        tones = int(excited.sum())
        frac = float(pin.sum() / total)
    else:
        coverage, tones, frac = 0.0, 0, 0.0
    peak = float(np.max(np.abs(x)))
    rms = float(np.sqrt(np.mean(x * x)))
    report = ExcitationReport(spec=spec.to_string(), rate=float(rate), period_ticks=int(n), peak=peak, rms=rms,
                              crest_factor=peak / rms if rms > 0 else float("inf"), band=(float(lo), float(hi)),
                              coverage=coverage, band_power_fraction=frac, tones=tones)
    return report, x, freqs, power
