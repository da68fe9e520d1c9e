"""The report of a whole run (``twsbr report OUTDIR``): one offline HTML page.

It reads the artifacts a run leaves in ``OUTDIR`` (``model.json``,
``controller.json``, ``lut.json``, ``firmware/<name>/build.json`` and
``pil.csv``, and the identification and tuning reports that
``twsbr identify --report`` and ``twsbr tune --report`` wrote into
``OUTDIR/report/``) and writes ``OUTDIR/report/index.html`` with its PNG
plots beside it. Nothing is fetched from the network: every asset is a local
file or embedded in the page.
"""

from __future__ import annotations

import csv
import html
import json
import re
from pathlib import Path
from typing import Callable

import numpy as np

from twsbr.errors import FileFormatError
from twsbr.files import atomic_write_text, read_json

__all__ = ["build_report", "IDENTIFY_REPORT", "TUNE_REPORT"]

#: Where ``twsbr demo`` asks ``identify`` and ``tune`` to write their reports.
IDENTIFY_REPORT = "identify.html"
TUNE_REPORT = "tune.html"

_CSS = """body{font-family:sans-serif;max-width:1150px;margin:1.5em auto;color:#222;line-height:1.4}
table{border-collapse:collapse;margin:0.8em 0;font-size:13px}td,th{border:1px solid #bbb;padding:3px 8px;
text-align:right}th{background:#eee}td.l,th.l{text-align:left}img{max-width:100%;display:block;margin:0.8em 0}
.warn{color:#a40}section{border-top:2px solid #ccc;margin-top:2em}nav a{margin-right:1em}
.sub h1{font-size:1.2em}.sub h2{font-size:1.05em}"""


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=90)
    _plt().close(fig)
    return path.name


def _esc(x) -> str:
    return html.escape(str(x))


def _fmt(v, spec: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool) and spec == "d":
        return format(int(v), "d")
    if isinstance(v, (int, float, np.floating)):
        return "-" if not np.isfinite(v) else format(float(v), spec)
    return _esc(v)


def _body(path: Path) -> str | None:
    """The body of one of our own HTML reports, to inline as a section."""
    if not path.exists():
        return None
    text = path.read_text(encoding="utf-8")
    m = re.search(r"<body[^>]*>(.*)</body>", text, re.S | re.I)
    return m.group(1) if m else None


def _truth_for(logs: list[str]) -> dict | None:
    """Ground-truth parameters when the log is one of the bundled datasets."""
    from twsbr.datasets import load, names
    from twsbr.datasets.bundled import data_file

    for name in names():
        if any(Path(p).resolve() == data_file(name).resolve() for p in logs):
            return load(name)[1]["robot"].to_dict()
    return None


def _log_section(logs: list[str], rep: Path) -> str:
    from scipy.signal import welch

    from twsbr.datasets import LogQuality, load_log

    if not logs:
        return "<p>No log named (give <code>--log</code>).</p>"
    parts = []
    for i, path in enumerate(logs):
        df = load_log(path)
        q = LogQuality.from_dict(df.attrs["quality"])
        t = df["t"].to_numpy()
        plt = _plt()
        fig, axes = plt.subplots(3, 1, figsize=(11, 8))
        axes[0].plot(t, df["u"], lw=0.5, label="u applied")
        axes[0].plot(t, df["r"], lw=0.5, label="r excitation")
        axes[0].axhline(255, color="k", lw=0.5, ls=":")
        axes[0].axhline(-255, color="k", lw=0.5, ls=":")
        axes[0].set_ylabel("PWM [counts]")
        axes[0].legend(loc="upper right")
        axes[1].plot(t, df["theta"], lw=0.5)
        axes[1].set_ylabel("theta [rad]")
        axes[1].set_xlabel("t [s]")
        fs = float(q.rate) if np.isfinite(q.rate) else 200.0
        for col in ("r", "u"):
            x = df[col].to_numpy(dtype=float)
            x = x[np.isfinite(x)]
            if len(x) > 64 and np.ptp(x) > 0:
                f, p = welch(x - x.mean(), fs=fs, nperseg=min(2048, len(x)))
                axes[2].semilogy(f[1:], p[1:], lw=0.8, label=col)
        axes[2].set_xlabel("frequency [Hz]")
        axes[2].set_ylabel("PSD [counts^2/Hz]")
        axes[2].legend(loc="upper right")
        axes[2].set_title("excitation spectrum")
        fig.tight_layout()
        png = _save(fig, rep / f"log{i}.png")
        rows = [("file", _esc(path)), ("rows", q.samples), ("duration [s]", _fmt(q.duration, ".1f")),
                ("rate [Hz]", _fmt(q.rate, ".1f")), ("jitter", _fmt(q.jitter, ".3g")),
                ("saturated [%]", _fmt(100 * q.saturation, ".2f")), ("gaps", len(q.gaps)),
                ("missing samples", q.missing_samples), ("falls", len(q.falls)), ("posture", _esc(q.posture))]
        parts.append("<table>" + "".join(f"<tr><th class='l'>{k}</th><td class='l'>{v}</td></tr>" for k, v in rows)
                     + "</table>")
        if q.problems:
            parts.append("<ul>" + "".join(f"<li class='warn'>{_esc(p)}</li>" for p in q.problems) + "</ul>")
        else:
            parts.append("<p>No problems found in the log.</p>")
        parts.append(f"<img src='{png}' alt='log {i}: input, excitation, tilt and spectrum'>")
    return "\n".join(parts)


def _params_section(model: dict, truth: dict | None) -> str:
    from twsbr.plant.params import PARAM_UNITS, RobotParams

    defaults = RobotParams().to_dict()
    head = "<tr><th class='l'>parameter</th><th>estimate</th><th>std</th><th>95 % interval</th><th>identifiable</th>" \
           "<th>default</th>" + ("<th>truth</th><th>error</th>" if truth else "") + "<th class='l'>unit</th></tr>"
    rows = []
    for name, p in model["params"].items():
        cells = (f"<td class='l'>{_esc(name)}</td><td>{_fmt(p['value'])}</td><td>{_fmt(p.get('std'))}</td>"
                 f"<td>[{_fmt(p['ci95'][0])}, {_fmt(p['ci95'][1])}]</td>"
                 f"<td>{'yes' if p.get('identifiable', True) else '<b>no</b>'}</td><td>{_fmt(defaults.get(name))}</td>")
        if truth:
            tv = truth.get(name)
            err = (p["value"] - tv) / tv * 100 if tv else None
            cells += f"<td>{_fmt(tv)}</td><td>{_fmt(err, '+.2f')} %</td>"
        rows.append(f"<tr>{cells}<td class='l'>{_esc(PARAM_UNITS.get(name, ''))}</td></tr>")
    known = ", ".join(f"{_esc(k)} = {_fmt(v)}" for k, v in model.get("known", {}).items())
    fit = ", ".join(f"{_esc(k)} {_fmt(v, '.1f')} %" for k, v in model.get("fit", {}).items())
    warn = "".join(f"<li class='warn'>{_esc(w)}</li>" for w in model.get("warnings", []))
    return (f"<table>{head}{''.join(rows)}</table><p>Known (measured): {known}.</p>"
            f"<p>k-step-ahead fits (NRMSE): {fit}.</p>" + (f"<ul>{warn}</ul>" if warn else ""))


def _controller_section(outdir: Path, rep: Path) -> str:
    from twsbr.fuzzy import load_controller
    from twsbr.fuzzy.fixed_point import load_program
    from twsbr.fuzzy.plot import plot_controller

    ctrl = outdir / "controller.json"
    if not ctrl.exists():
        return "<p>No controller.json (run <code>twsbr tune</code>).</p>"
    desc = load_controller(ctrl)
    program = load_program(outdir / "lut.json") if (outdir / "lut.json").exists() else None
    plot_controller(desc, rep / "controller.png", lut=program.lut if program is not None else None)
    parts = [f"<p>Controller <b>{_esc(desc.name)}</b>: Kp = {_fmt(desc.Kp)}, Kd = {_fmt(desc.Kd)}, "
             f"Ki = {_fmt(desc.Ki)}, Ku = {_fmt(desc.Ku)}, wheel-speed path Kv = {_fmt(desc.speed.Kv)}, "
             f"Kx = {_fmt(desc.speed.Kx)}.</p>"]
    if program is not None:
        lut = program.lut
        stats = ", ".join(f"{_esc(k)} {_fmt(v)}" for k, v in lut.stats.items() if isinstance(v, (int, float)))
        parts.append(f"<p>Lookup table (lut.json): {lut.e.n} x {lut.d.n} breakpoints ({_esc(lut.grid)} grid), "
                     f"{lut.e.n * lut.d.n} int16 values in flash. {stats}</p>")
    parts.append("<img src='controller.png' alt='membership functions, control surface and LUT error map'>")
    return "\n".join(parts)


def _firmware_section(outdir: Path, rep: Path) -> str:
    builds = sorted((outdir / "firmware").glob("*/build.json")) if (outdir / "firmware").exists() else []
    if not builds:
        return "<p>No firmware build (run <code>twsbr firmware lut.json -o firmware --build --verify</code>).</p>"
    parts = []
    for path in builds:
        doc = json.loads(path.read_text(encoding="utf-8"))
        b, v = doc.get("build", {}), doc.get("verify", {})
        rows = [("sketch", _esc(doc.get("ino", path.parent.name))), ("flash [bytes]", _fmt(b.get("flash"), "d")),
                ("static RAM [bytes]", _fmt(b.get("ram"), "d")),
                ("control step [cycles, max]", _fmt(v.get("control_cycles_max"), "d")),
                ("200 Hz tick [cycles, max]", _fmt(v.get("tick_cycles_max"), "d")),
                ("tick [us at 16 MHz]", _fmt(v["tick_cycles_max"] / 16 if v.get("tick_cycles_max") else None, ".0f")),
                ("simavr balances", "yes" if v.get("pil_balanced") else "no"),
                ("max |theta_PIL - theta_python| [rad]", _fmt(v.get("theta_max_abs_diff"))),
                ("rms |theta_PIL - theta_python| [rad]", _fmt(v.get("theta_rms_diff")))]
        parts.append("<table>" + "".join(f"<tr><th class='l'>{k}</th><td>{x}</td></tr>" for k, x in rows) + "</table>")
        pil = path.parent / "pil.csv"
        if pil.exists():
            with open(pil, newline="", encoding="utf-8") as fh:
                data = list(csv.DictReader(fh))
            cols = {k: np.array([float(r[k]) for r in data]) for k in data[0]} if data else {}
            if {"t", "theta_pil", "theta_python"} <= set(cols):
                plt = _plt()
                fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
                axes[0].plot(cols["t"], cols["theta_pil"], label="simavr (ATmega328P running the sketch)")
                axes[0].plot(cols["t"], cols["theta_python"], "--", label="Python simulation, same controller")
                axes[0].set_ylabel("theta [rad]")
                axes[0].legend()
                if {"pwm_pil", "pwm_python"} <= set(cols):
                    axes[1].plot(cols["t"], cols["pwm_pil"], lw=0.7, label="simavr PWM")
                    axes[1].plot(cols["t"], cols["pwm_python"], "--", lw=0.7, label="Python PWM")
                    axes[1].legend()
                axes[1].set_ylabel("u [counts]")
                axes[1].set_xlabel("t [s]")
                fig.suptitle("Processor-in-the-loop: the firmware in simavr against the Python simulation")
                fig.tight_layout()
                name = _save(fig, rep / f"pil_{path.parent.name}.png")
                parts.append(f"<img src='{name}' alt='processor-in-the-loop trajectory'>")
    return "\n".join(parts)


def build_report(outdir, *, logs=None, progress: Callable[[str], None] | None = None) -> dict:
    """Write ``OUTDIR/report/index.html`` from the artifacts in ``OUTDIR``.

    Parameters
    ----------
    outdir : path-like
        The run's folder; needs at least ``model.json``.
    logs : list of str, optional
        The identification logs (default: those recorded in ``model.json``).
    progress : callable, optional
        Receives one-line messages.

    Returns
    -------
    dict
        ``{"index": path, "images": [...], "sections": [...]}``.
    """
    outdir = Path(outdir)
    if not outdir.is_dir():
        raise FileFormatError(f"{outdir}: no such folder")
    model = read_json(outdir / "model.json", "twsbr.model")
    rep = outdir / "report"
    rep.mkdir(parents=True, exist_ok=True)
    logs = list(logs or model.get("source", {}).get("logs", []))
    truth = _truth_for(logs) if logs else None
    sections = [
        ("log", "Log quality", lambda: _log_section(logs, rep)),
        ("identification", "Identification", lambda: _params_section(model, truth)),
        ("identification-detail", "Identification: predictions, residuals, frequency response",
         lambda: _body(rep / IDENTIFY_REPORT) or "<p>Run <code>twsbr identify ... --report report/identify.html</code>"
                                                  " for the prediction, residual and frequency-response plots.</p>"),
        ("controller", "Tuned controller and lookup table", lambda: _controller_section(outdir, rep)),
        ("comparison", "Comparison with the paper's controllers, the best PD and an LQR",
         lambda: _body(rep / TUNE_REPORT) or "<p>Run <code>twsbr tune ... --report report/tune.html</code>"
                                              " for the comparison.</p>"),
        ("firmware", "Firmware", lambda: _firmware_section(outdir, rep)),
    ]
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>twsbr report</title>",
             f"<style>{_CSS}</style></head><body><h1>twsbr report</h1>",
             "<p>log &rarr; identify &rarr; tune &rarr; lut &rarr; firmware, from the files in this folder.</p><nav>"
             + "".join(f"<a href='#{key}'>{_esc(title)}</a>" for key, title, _ in sections) + "</nav>"]
    for key, title, render in sections:
        if progress:
            progress(f"report: {title}")
        parts.append(f"<section id='{key}' class='sub'><h2>{_esc(title)}</h2>{render()}</section>")
    parts.append("</body></html>")
    index = rep / "index.html"
    atomic_write_text(index, "\n".join(parts) + "\n")
    images = sorted(p.name for p in rep.glob("*.png"))
    return {"index": str(index), "images": images, "sections": [k for k, _, _ in sections]}
