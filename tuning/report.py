"""The HTML report of a tuning run: metrics table and PNG plots (embedded).

Contents: the comparison table (settling time, overshoot, effort, ...) for
every controller, nominal and perturbed; plots like the paper's figures
(theta, omega and the control action against time, nominal and with the
added mass); the tuned membership functions and control surface; the
convergence history of both searches; the ensemble and the recovery scan.
One self-contained file (PNG images as data URIs), written atomically.
"""

from __future__ import annotations

import base64
import html
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twsbr.files import atomic_write_text  # noqa: E402
from twsbr.tuning.compare import LABELS  # noqa: E402
from twsbr.tuning.fastfis import surface  # noqa: E402

__all__ = ["write_report", "render_report"]

_COLORS = {"pid": "tab:blue", "leadlag": "tab:orange", "paper_flc": "tab:gray", "lqr": "tab:purple",
           "best_pd": "tab:green", "tuned_flc": "tab:red"}


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _time_plots(comparison, condition: str) -> str:
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for c, per in comparison.traces.items():
        tr = per.get(condition)
        if tr is None:
            continue
        kw = {"color": _COLORS.get(c), "label": LABELS.get(c, c), "lw": 1.6 if c == "tuned_flc" else 0.9}
        axes[0].plot(tr["t"], tr["theta"], **kw)
        axes[1].plot(tr["t"], tr["omega"], **kw)
        axes[2].plot(tr["t"], tr["u"], **kw)
    axes[0].axhspan(-0.01, 0.01, color="k", alpha=0.08, lw=0)
    axes[0].set_ylim(-0.35, 0.35)
    axes[1].set_ylim(-6, 6)
    axes[0].set_ylabel("theta [rad]")
    axes[1].set_ylabel("omega [rad/s]")
    axes[2].set_ylabel("u [PWM counts]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=7, ncol=3, loc="upper right")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{condition}: released at {comparison.tilt:g} rad")
    return _png(fig)


def _zoom_plot(comparison) -> str:
    fig, ax = plt.subplots(1, 1, figsize=(9, 3))
    for c in ("lqr", "best_pd", "tuned_flc"):
        tr = comparison.traces.get(c, {}).get("nominal")
        if tr is None:
            continue
        sel = tr["t"] <= 3.0
        ax.plot(tr["t"][sel], tr["theta"][sel], color=_COLORS[c], label=LABELS[c])
    ax.axhspan(-0.01, 0.01, color="k", alpha=0.08, lw=0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("theta [rad]")
    ax.set_title("first 3 s, nominal (band: +/-0.01 rad)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _png(fig)


def _mf_plots(desc) -> str:
    fis = desc.fis
    fig, axes = plt.subplots(1, 3, figsize=(12, 3))
    for ax, var, label in ((axes[0], fis.inputs[0], "e (tilt) [universe]"),
                           (axes[1], fis.inputs[1], "de (rate) [universe]")):
        x = np.linspace(var.lo, var.hi, 801)
        mu = var.memberships(x)
        for k, s in enumerate(var.sets):
            ax.plot(x, mu[:, k], label=s.name)
        ax.set_xlabel(label)
        ax.set_ylim(-0.02, 1.05)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    ax = axes[2]
    if fis.kind == "mamdani":
        var = fis.output
        x = np.linspace(var.lo, var.hi, 801)
        mu = var.memberships(x)
        for k, s in enumerate(var.sets):
            ax.plot(x, mu[:, k], label=s.name)
        ax.set_xlabel("output [universe]")
    else:
        vals = np.asarray(fis.output.values)
        ax.stem(vals, np.ones_like(vals))
        for v, n in zip(vals, fis.output.names):
            ax.annotate(n, (v, 1.02), ha="center", fontsize=7)
        ax.set_xlabel("output constants [universe]")
        ax.set_ylim(0, 1.15)
    ax.grid(alpha=0.3)
    fig.suptitle(f"tuned sets: Kp={desc.Kp:.4g} counts/rad, Kd={desc.Kd:.4g} counts/(rad/s), Ku={desc.Ku:.3g}")
    return _png(fig)


def _surface_plot(desc) -> str:
    fis = desc.fis
    ve, vd = fis.inputs
    e = np.linspace(ve.lo, ve.hi, 161)
    d = np.linspace(vd.lo, vd.hi, 161)
    E, D = np.meshgrid(e, d, indexing="ij")
    U = desc.Ku * desc.full_scale * surface(fis, E, D)
    fig = plt.figure(figsize=(11, 4))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot_surface(E * desc.full_scale / max(desc.Kp, 1e-12), D * desc.full_scale / max(desc.Kd, 1e-12), U,
                    cmap="coolwarm", linewidth=0, antialiased=True)
    ax.set_xlabel("theta [rad]")
    ax.set_ylabel("omega [rad/s]")
    ax.set_zlabel("u_F [counts]")
    ax2 = fig.add_subplot(1, 2, 2)
    im = ax2.contourf(E * desc.full_scale / max(desc.Kp, 1e-12), D * desc.full_scale / max(desc.Kd, 1e-12), U,
                      levels=31, cmap="coolwarm")
    fig.colorbar(im, ax=ax2, label="u_F [counts]")
    ax2.set_xlabel("theta [rad]")
    ax2.set_ylabel("omega [rad/s]")
    ax2.set_title("fuzzy term u_F over the input ranges")
    return _png(fig)


def _history_plot(result) -> str:
    fig, ax = plt.subplots(1, 1, figsize=(9, 3.5))
    k = 0
    for stage in (result.pd, result.flc):
        phases: dict = {}
        for g in stage.history:
            # The refinement draws new noise every generation: its best-so-far is the luckiest
            # draw, so it is drawn as each generation's median.
            phases.setdefault(g.phase, []).append(g.median if g.phase.endswith("refine") else g.best)
        for phase, best in phases.items():
            xs = np.arange(k, k + len(best))
            label = f"{phase} (generation median)" if phase.endswith("refine") else phase
            ax.semilogy(xs, np.minimum(best, 1e4), marker=".", ms=3, label=label)
            k += len(best)
    ax.set_xlabel("generation (all stages)")
    ax.set_ylabel("ensemble cost")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=3)
    ax.set_title("convergence (the linear phases' costs are on the linear model)")
    return _png(fig)


def _fmt(v, spec=".3f"):
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "&infin;" if v is not None and v > 0 else "&ndash;"
    return format(v, spec)


def _table(comparison) -> str:
    cols = [("settling_time", "settling [s]", ".3f"), ("overshoot", "overshoot [rad]", ".4f"),
            ("rms_u", "RMS |u|", ".1f"), ("max_abs_u", "max |u|", ".0f"),
            ("saturation_fraction", "saturated", ".3f"), ("sum_abs_du", "&Sigma;|&Delta;u|", ".0f"),
            ("itae", "ITAE", ".4f"), ("max_abs_x", "max |x| [m]", ".3f"), ("fell", "fell", "")]
    head = "".join(f"<th>{c[1]}</th>" for c in cols)
    rows = []
    for row in comparison.table():
        cells = "".join(f"<td>{_fmt(row[k], s) if s else _fmt(row[k])}</td>" for k, _, s in cols)
        cls = ' class="tuned"' if row["controller"] == "tuned_flc" else ""
        rows.append(f"<tr{cls}><td>{html.escape(row['label'])}</td><td>{row['condition']}</td>{cells}</tr>")
    return (f"<table><tr><th>controller</th><th>condition</th>{head}</tr>" + "".join(rows) + "</table>")


def render_report(result, comparison, model) -> str:
    """The report as an HTML string."""
    esc = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>twsbr tune report</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:1em auto;} table{border-collapse:"
             "collapse;font-size:12px} td,th{border:1px solid #ccc;padding:2px 6px;text-align:right} "
             "td:first-child,td:nth-child(2){text-align:left} tr.tuned{background:#fee} img{max-width:100%}"
             "</style></head><body>",
             "<h1>Fuzzy controller tuning</h1>",
             f"<p>Model: {esc(str(model.source))}. Search: {esc(result.options.get('optimizer', ''))}, seed "
             f"{result.options.get('seed')}, start {esc(str(result.options.get('start')))}, tuned "
             f"{esc(', '.join(result.options.get('tune', [])))}, budget {result.options.get('budget_seconds', 0):.0f} s. "
             f"Ensemble cost (worst case over {len(result.ensemble)} plants, "
             f"{len(result.scenarios)} scenarios, {result.options.get('horizon')} s): tuned FLC "
             f"<b>{result.cost:.4g}</b> (firmware arithmetic, compiled table), best PD <b>{result.pd.cost:.4g}</b>, "
             f"start {result.start_cost:.4g}.</p>"]
    if comparison is not None:
        parts += [f"<h2>Comparison ({comparison.duration:g} s, released at {comparison.tilt:g} rad, "
                  "identified nonlinear model)</h2>", _table(comparison)]
        if comparison.recovery:
            rec = ", ".join(f"{LABELS.get(k, k)}: {v['max_tilt']:.3f} rad" for k, v in comparison.recovery.items())
            parts.append(f"<p>Largest recoverable initial tilt (10 s runs, nominal robot): {esc(rec)}.</p>")
        parts += ["<h2>Tilt, tilt rate and control action</h2>",
                  f"<img src='{_time_plots(comparison, 'nominal')}'>",
                  f"<img src='{_time_plots(comparison, 'added_mass')}'>",
                  f"<img src='{_zoom_plot(comparison)}'>"]
    parts += ["<h2>Tuned membership functions and control surface</h2>",
              f"<img src='{_mf_plots(result.controller)}'>", f"<img src='{_surface_plot(result.controller)}'>",
              "<h2>Convergence</h2>", f"<img src='{_history_plot(result)}'>",
              "<h2>Ensemble</h2><table><tr><th>plant</th><th>m [kg]</th><th>l [m]</th><th>Jc</th><th>Ku</th>"
              "<th>mu1</th><th>dead</th></tr>"]
    for lab, p in zip(result.ensemble.labels, result.ensemble.params):
        parts.append(f"<tr><td>{esc(lab)}</td><td>{p.m:.4g}</td><td>{p.l:.4g}</td><td>{p.Jc:.4g}</td>"
                     f"<td>{p.Ku:.4g}</td><td>{p.mu1:.4g}</td><td>{p.dead:.3g}</td></tr>")
    parts.append("</table>")
    lut = result.lut_report
    parts.append(f"<p>Firmware table: {lut.get('shape')} ({lut.get('bytes')} bytes), max error "
                 f"{100 * float(lut.get('max_error', float('nan'))):.3g} % of full scale.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(path, result, comparison, model) -> None:
    """Write the report to ``path`` (atomically)."""
    atomic_write_text(path, render_report(result, comparison, model))
