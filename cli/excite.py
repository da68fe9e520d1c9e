"""``twsbr excite``: show an excitation signal, its spectrum and how much of the band it covers."""

from __future__ import annotations

import argparse

import numpy as np

from twsbr.cli.common import emit_json
from twsbr.errors import ParameterError

__all__ = ["HELP", "add_arguments", "run"]

HELP = "describe an excitation (PRBS, multisine, chirp): crest factor, spectrum, band coverage"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", metavar="SPEC",
                        help="e.g. prbs:amp=40,hold=4,seed=1,order=10 | multisine:amp=40,fmin=0.1,fmax=15,period=10 | "
                             "chirp:amp=40,fmin=0.1,fmax=15,period=20")
    parser.add_argument("--rate", type=float, default=200.0, help="control loop rate [Hz] (default 200)")
    parser.add_argument("--band", metavar="LO,HI", help="band to assess [Hz] (default: the signal's own)")
    parser.add_argument("--plot", metavar="PNG", nargs="?", const="excite.png",
                        help="plot the signal and its spectrum to a PNG file (default excite.png)")
    parser.add_argument("-o", "--output", metavar="CSV", help="write one period (tick, t, r) as CSV")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON document")


def _band(text):
    if not text:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise ParameterError(f"--band expects LO,HI in Hz, got {text!r}") from None
    if not 0 <= lo < hi:
        raise ParameterError(f"--band needs 0 <= LO < HI, got {text!r}")
    return lo, hi


def _plot(path, spec, report, x, freqs, power, rate):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twsbr.files import atomic_write_bytes
    import io

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6))
    n = min(len(x), int(10 * rate))
    a1.step(np.arange(n) / rate, x[:n], where="post", lw=0.8)
    a1.set_xlabel("t [s]")
    a1.set_ylabel("r [PWM counts]")
    a1.set_title(f"{report.spec}  (crest factor {report.crest_factor:.2f})")
    db = 10 * np.log10(np.maximum(power[1:], 1e-12))
    a2.semilogx(freqs[1:], db, lw=0.8)
    lo, hi = report.band
    a2.axvspan(max(lo, freqs[1]), hi, color="tab:green", alpha=0.15,
               label=f"band {lo:.3g}-{hi:.3g} Hz, coverage {100 * report.coverage:.0f} %")
    a2.set_ylim(max(db.max() - 60, db.min()), db.max() + 5)
    a2.set_xlabel("f [Hz]")
    a2.set_ylabel("power [dB counts^2]")
    a2.legend(loc="lower left")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run(args: argparse.Namespace) -> int:
    from twsbr.datasets.excitation import analyze_excitation, parse_excitation
    from twsbr.files import atomic_write_text

    if args.rate <= 0:
        raise ParameterError("--rate must be > 0 Hz")
    spec = parse_excitation(args.spec)
    report, x, freqs, power = analyze_excitation(spec, rate=args.rate, band=_band(args.band))
    fields = spec.to_fields(args.rate)
    if args.plot:
        _plot(args.plot, spec, report, x, freqs, power, args.rate)
    if args.output:
        lines = ["tick,t,r"] + [f"{i},{i / args.rate:.6f},{int(v)}" for i, v in enumerate(x)]
        atomic_write_text(args.output, "\n".join(lines) + "\n")
    if args.json:
        emit_json({**report.to_dict(), "frame_fields": fields.to_dict(), "plot": args.plot,
                   "output": args.output})
        return 0
    lo, hi = report.band
    print(f"excitation     {report.spec}")
    print(f"period         {report.period_ticks} ticks = {report.period_ticks / args.rate:.3f} s at {args.rate:g} Hz")
    print(f"peak / rms     {report.peak:.1f} / {report.rms:.2f} counts, crest factor {report.crest_factor:.3f}")
    print(f"band           {lo:.4g} - {hi:.4g} Hz: {100 * report.coverage:.1f} % of its {report.tones} "
          f"excited bins within 10 dB, {100 * report.band_power_fraction:.1f} % of the power inside")
    print(f"frame fields   {fields.to_dict()}")
    if args.plot:
        print(f"plot           {args.plot}")
    return 0
