"""Figures: membership functions, control surface, rule table, LUT error map (matplotlib, Agg)."""

from __future__ import annotations

import io

import numpy as np

from twsbr.files import atomic_write_bytes
from twsbr.fuzzy.description import ControllerDescription
from twsbr.fuzzy.fis import FIS
from twsbr.fuzzy.lut_table import Lut
from twsbr.fuzzy.sets import Variable

__all__ = ["plot_controller", "plot_lut_error", "lut_error_map"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _plot_var(ax, var: Variable, title: str) -> None:
    x = np.linspace(var.lo, var.hi, 801)
    for s in var.sets:
        ax.plot(x, s(x), label=s.name)
    ax.set_xlim(var.lo, var.hi)
    ax.set_ylim(-0.02, 1.05)
    ax.set_title(title)
    ax.legend(fontsize=6, ncol=3, loc="upper center")


def _plot_output(ax, fis: FIS) -> None:
    if isinstance(fis.output, Variable):
        _plot_var(ax, fis.output, f"output {fis.output.name} ({fis.defuzz})")
    else:
        ax.stem(fis.output.values, np.ones(len(fis.output.values)))
        ax.set_xlim(*fis.output.universe)
        ax.set_title(f"output {fis.output.name} constants (Sugeno)")


def lut_error_map(desc: ControllerDescription, lut: Lut, points: int = 301) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(xe, xd, err)``: error of the table against the exact FIS [% of full scale] on a grid."""
    ve, vd = desc.fis.inputs
    xe = np.linspace(ve.lo, ve.hi, points)
    xd = np.linspace(vd.lo, vd.hi, points)
    E, D = np.meshgrid(xe, xd, indexing="ij")
    err = (lut.interpolate(E, D) - desc.flc_counts(E, D)) / desc.output_full_scale * 100.0
    return xe, xd, err


def _error_panel(ax, desc, lut) -> None:
    xe, xd, err = lut_error_map(desc, lut)
    lim = max(float(np.abs(err).max()), 1e-9)
    im = ax.imshow(err.T, origin="lower", extent=(xe[0], xe[-1], xd[0], xd[-1]), cmap="RdBu_r",
                   vmin=-lim, vmax=lim, aspect="auto")
    for b in lut.e.universe_points():
        ax.axvline(b, color="k", lw=0.2, alpha=0.4)
    for b in lut.d.universe_points():
        ax.axhline(b, color="k", lw=0.2, alpha=0.4)
    ax.set_title(f"LUT error % FS ({lut.e.n}x{lut.d.n}, max {lim:.3g})")
    ax.set_xlabel("x_e")
    ax.set_ylabel("x_de")
    ax.figure.colorbar(im, ax=ax)


def plot_controller(desc: ControllerDescription, path, *, lut: Lut | None = None) -> None:
    """MFs of both inputs and the output, control surface, rule table and (with ``lut``) the LUT error map."""
    plt = _plt()
    fis = desc.fis
    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    _plot_var(axes[0, 0], fis.inputs[0], f"input {fis.inputs[0].name}")
    _plot_var(axes[0, 1], fis.inputs[1], f"input {fis.inputs[1].name}")
    _plot_output(axes[0, 2], fis)
    ve, vd = fis.inputs
    xe = np.linspace(ve.lo, ve.hi, 201)
    xd = np.linspace(vd.lo, vd.hi, 201)
    E, D = np.meshgrid(xe, xd, indexing="ij")
    U = desc.flc_counts(E, D)
    ax = axes[1, 0]
    cs = ax.contourf(xe, xd, U.T, levels=31, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="u_F [counts]")
    ax.set_title("control surface Ku S FIS(x_e, x_de)")
    ax.set_xlabel("x_e")
    ax.set_ylabel("x_de")
    ax = axes[1, 1]
    if lut is not None:
        _error_panel(ax, desc, lut)
    else:
        ax.axis("off")
        ax.text(0.5, 0.5, "no lookup table given\n(twsbr fuzzy plot --lut lut.json)", ha="center", va="center")
    ax = axes[1, 2]
    table = fis.rule_table()
    if table is not None:
        names = fis.output.sets if isinstance(fis.output, Variable) else None
        ax.imshow(table.T, origin="lower", cmap="coolwarm", aspect="auto")
        for i in range(table.shape[0]):
            for j in range(table.shape[1]):
                label = names[table[i, j]].name if names else f"{fis.output.values[table[i, j]]:.2g}"
                ax.text(i, j, label, ha="center", va="center", fontsize=7)
        ax.set_xticks(range(table.shape[0]), [s.name for s in ve.sets], fontsize=7)
        ax.set_yticks(range(table.shape[1]), [s.name for s in vd.sets], fontsize=7)
        ax.set_title("rule table (e across, de up)")
    else:
        ax.axis("off")
        ax.text(0.5, 0.5, f"{len(fis.rules)} rules (not a full table)", ha="center", va="center")
    fig.suptitle(f"{desc.name}: Kp={desc.Kp:g} Kd={desc.Kd:g} Ki={desc.Ki:g} Ku={desc.Ku:g} "
                 f"Kv={desc.speed.Kv:g} Kx={desc.speed.Kx:g}")
    fig.tight_layout()
    _save(fig, path)


def plot_lut_error(desc: ControllerDescription, lut: Lut, path) -> None:
    """Heat map of the table's error against the exact FIS."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6))
    _error_panel(ax, desc, lut)
    fig.tight_layout()
    _save(fig, path)
