"""HTML report of an identification: parameter table, predictions, residual tests, frequency response.

One self-contained HTML file (the PNG plots are embedded as base64, no
external assets), rendered with matplotlib's Agg backend so it works
offline and headless.
"""

from __future__ import annotations

import base64
import html
import io

import numpy as np

from twsbr.files import atomic_write_text

__all__ = ["render_report", "write_report"]


def _mpl():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    _mpl().close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(b64: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}"/>'


def _fmt(v) -> str:
    if v is None:
        return "-"
    try:
        v = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    if not np.isfinite(v):
        return "-"
    return f"{v:.5g}"


def _prediction_plot(result, k: int = 10):
    """Measured vs k-step predicted theta, omega, x over a few seconds of validation data."""
    plt = _mpl()
    preds = result.plots.get("greybox_predictions")
    chans = [c for c in ("theta", "omega", "x")]
    fig, axes = plt.subplots(len(chans), 1, figsize=(9, 6.5), sharex=True)
    title = f"{k}-step-ahead predictions on {result.validation}"
    if preds is not None and preds.pred:
        j = int(np.argmax([t.size for t in preds.t0]))
        t0 = preds.t0[j]
        dt = result.greybox.window / max(int(round(result.greybox.window / (1.0 / 200.0))), 1)
        frames = result.plots.get("val_frames") or []
        tcol = None
        if j < len(frames):
            tcol = frames[j]["t"].to_numpy(float)
        n = min(t0.size, int(5.0 / (np.median(np.diff(tcol)) if tcol is not None and tcol.size > 1 else dt)))
        sel = slice(0, max(n, 2))
        tt = tcol[t0[sel] + k] if tcol is not None else (t0[sel] + k) * dt
        for ax, c in zip(axes, chans):
            if c in preds.pred[j]:
                ax.plot(tt, preds.meas[j][c][sel, k], "k-", lw=1.0, label="measured")
                ax.plot(tt, preds.pred[j][c][sel, k], "r--", lw=1.0, label=f"grey-box, {k} steps ahead")
            ax.set_ylabel({"theta": "theta [rad]", "omega": "omega [rad/s]", "x": "x [m]"}[c])
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
    elif result.blackbox is not None and result.plots.get("blackbox_pieces"):
        from twsbr.sysid.blackbox import predict_kstep

        u, y = max(result.plots["blackbox_pieces"], key=lambda p: len(p[0]))
        uc, yc = u - u.mean(), y - y.mean(axis=0)
        kk = min(k, max(len(u) // 4, 1))
        idx, yh = predict_kstep(result.blackbox, uc, yc, [kk])[kk]
        n = min(idx.size, int(20.0 / result.blackbox.dt))
        tt = idx[:n] * result.blackbox.dt
        for ax, c in zip(axes, chans):
            if c in result.blackbox.outputs:
                jj = result.blackbox.outputs.index(c)
                ax.plot(tt, yc[idx[:n], jj], "k-", lw=1.0, label="measured (mean removed)")
                ax.plot(tt, yh[:n, jj], "b--", lw=1.0, label=f"black-box, {kk} steps ahead")
            ax.set_ylabel(c)
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        title = f"{kk}-step-ahead black-box predictions"
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return _png(fig)


def _residual_plot(result):
    plt = _mpl()
    w = {k: v for k, v in result.whiteness.items() if isinstance(v, dict) and "acf" in v and v["acf"]}
    cross = result.whiteness.get("cross", {}) or {}
    n = max(len(w), 1)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n + 1, 5.5), squeeze=False)
    for j, (ch, d) in enumerate(w.items()):
        ax = axes[0, j]
        lags = np.arange(1, len(d["acf"]) + 1)
        ax.bar(lags, d["acf"], color="tab:blue", width=0.7)
        ax.axhline(d["band"], color="r", ls="--", lw=0.8)
        ax.axhline(-d["band"], color="r", ls="--", lw=0.8)
        ax.set_title(f"{ch}: residual autocorrelation", fontsize=9)
        ax.set_xlabel("lag [samples]")
        c = cross.get(ch)
        ax2 = axes[1, j]
        if c and c.get("ccf"):
            ax2.bar(c["lags"], c["ccf"], color="tab:green", width=0.7)
            ax2.axhline(c["band"], color="r", ls="--", lw=0.8)
            ax2.axhline(-c["band"], color="r", ls="--", lw=0.8)
        ax2.set_title(f"{result.whiteness.get('cross_input', 'u')} -> {ch} residual cross-correlation", fontsize=9)
        ax2.set_xlabel("lag [samples]")
    fig.suptitle("Residual tests (95 % bands)")
    fig.tight_layout()
    return _png(fig)


def _frequency_plot(result):
    """Empirical response from the excitation (S_yr / S_ur) against the models' Bode plots."""
    from twsbr.sysid.validation import empirical_frequency_response

    plt = _mpl()
    frames = result.plots.get("est_frames") or []
    outs = [c for c in ("omega", "x") if frames and c in frames[0].columns]
    if not frames or "r" not in frames[0].columns or not outs:
        return None
    f = max(frames, key=len)
    r = f["r"].to_numpy(float)
    if not np.isfinite(r).all() or np.std(r) == 0:
        return None
    dt = float(np.median(np.diff(f["t"].to_numpy(float))))
    y = f[outs].to_numpy(float)
    freqs, G, coh = empirical_frequency_response(f["u"].to_numpy(float), y, r, dt)
    sel = (freqs > 0) & (coh > 0.3)
    fig, axes = plt.subplots(2, len(outs), figsize=(5 * len(outs), 6), squeeze=False)
    fm = np.logspace(np.log10(max(freqs[1], 0.05)), np.log10(0.45 / dt), 200)
    for j, name in enumerate(outs):
        ax, axp = axes[0, j], axes[1, j]
        ax.loglog(freqs[sel], np.abs(G[sel, j]), "k.", ms=3, label="from excitation (S_yr/S_ur)")
        axp.semilogx(freqs[sel], np.degrees(np.angle(G[sel, j])), "k.", ms=3)
        if result.linear is not None:
            C = np.zeros((1, 4))
            C[0, {"omega": 3, "x": 0}[name]] = 1.0
            A, B = result.linear.A, result.linear.B
            H = np.array([(C @ np.linalg.solve(np.exp(2j * np.pi * fk * result.linear.dt) * np.eye(4) - A, B))[0, 0]
                          for fk in fm])
            ax.loglog(fm, np.abs(H), "r-", lw=1.2, label="grey-box linearization")
            axp.semilogx(fm, np.degrees(np.angle(H)), "r-", lw=1.2)
        if result.blackbox is not None and name in result.blackbox.outputs:
            H = result.blackbox.frequency_response(fm)[:, result.blackbox.outputs.index(name)]
            ax.loglog(fm, np.abs(H), "b--", lw=1.2, label=f"black-box (order {result.blackbox.order})")
            axp.semilogx(fm, np.degrees(np.angle(H)), "b--", lw=1.2)
        ax.set_title(f"{name} / u", fontsize=10)
        ax.set_ylabel("|G| [SI per count]")
        axp.set_ylabel("phase [deg]")
        axp.set_xlabel("f [Hz]")
        ax.grid(alpha=0.3, which="both")
        axp.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("Frequency response (plant, closed-loop consistent estimate)")
    fig.tight_layout()
    return _png(fig)


def render_report(result, *, title: str = "twsbr identify") -> str:
    """The report as one HTML string."""
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 8px;"
             "text-align:right}th{background:#eee}td.l{text-align:left}.warn{color:#a40}"
             "img{max-width:100%;display:block;margin:1em 0}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             f"<p>Orientation: <b>{html.escape(result.orientation)}</b>. Fits computed on "
             f"{html.escape(result.validation)}.</p>"]
    if result.warnings:
        parts.append("<h2>Warnings</h2><ul>" + "".join(f"<li class='warn'>{html.escape(w)}</li>"
                                                       for w in result.warnings) + "</ul>")
    parts.append("<h2>Parameters</h2>")
    if result.estimates:
        rows = "".join(
            f"<tr><td class='l'>{html.escape(n)}</td><td>{_fmt(e.value)}</td><td>{_fmt(e.std)}</td>"
            f"<td>[{_fmt(e.ci95[0])}, {_fmt(e.ci95[1])}]</td><td>{'yes' if e.identifiable else '<b>no</b>'}</td>"
            f"<td class='l'>{html.escape(e.unit)}</td></tr>"
            for n, e in list(result.estimates.items()) + list(result.nuisance.items()))
        parts.append("<table><tr><th>parameter</th><th>estimate</th><th>std</th><th>95 % interval</th>"
                     f"<th>identifiable</th><th>unit</th></tr>{rows}</table>")
    else:
        parts.append("<p>No grey-box parameters (see the warnings).</p>")
    parts.append("<p>Known: " + ", ".join(f"{html.escape(k)} = {_fmt(v)}" for k, v in result.known.items()) + "</p>")
    if result.fit:
        parts.append("<h2>Fit (NRMSE %, k-step-ahead)</h2><table><tr><th></th>"
                     + "".join(f"<th>{html.escape(k)}</th>" for k in result.fit) + "</tr>")
        parts.append("<tr><td class='l'>" + ("grey-box" if result.greybox is not None else "black-box") + "</td>"
                     + "".join(f"<td>{_fmt(v)}</td>" for v in result.fit.values()) + "</tr>")
        if result.greybox is not None and result.blackbox_fit:
            parts.append("<tr><td class='l'>black-box</td>" + "".join(
                f"<td>{_fmt(result.blackbox_fit.get(k))}</td>" for k in result.fit) + "</tr>")
        parts.append("</table>")
    if result.linear is not None:
        poles = sorted(result.linear.poles, key=lambda z: z.real)
        parts.append("<p>Grey-box linearization poles [1/s]: " + ", ".join(
            f"{z.real:.4g}{z.imag:+.3g}j" if abs(z.imag) > 1e-9 else f"{z.real:.4g}" for z in poles) + "</p>")
    if result.blackbox is not None:
        cp = result.blackbox.continuous_poles
        parts.append(f"<p>Black-box model: order {result.blackbox.order}, outputs "
                     f"{html.escape(', '.join(result.blackbox.outputs))}; poles [1/s]: " + ", ".join(
                         f"{z.real:.4g}{z.imag:+.3g}j" if abs(z.imag) > 1e-9 else f"{z.real:.4g}"
                         for z in sorted(cp, key=lambda z: z.real)) + "</p>")
    parts.append("<h2>Measured and predicted</h2>" + _img(_prediction_plot(result), "predictions"))
    if result.whiteness:
        parts.append("<h2>Residuals</h2>" + _img(_residual_plot(result), "residual tests"))
    fr = _frequency_plot(result)
    if fr is not None:
        parts.append("<h2>Frequency response</h2>" + _img(fr, "frequency response"))
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(path, result, *, title: str = "twsbr identify") -> None:
    """Write the HTML report atomically."""
    atomic_write_text(path, render_report(result, title=title))
