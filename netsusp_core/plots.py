"""PNG plots for the CLI and the launcher (the paper's Figures 3-6 layout).

Writes files, prints nothing.  One panel per signal (SMA, SD, TD, u); every figure is
drawn by :func:`plot_panels` from named curves.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

from netsusp_core.types import FloatArray, RealArray  # noqa: E402

__all__ = ["PANELS", "Curve", "Shading", "plot_panels", "plot_comparison", "plot_histograms"]

#: signal key, axis label, file name of its own figure
PANELS = (
    ("sma", "Sprung-mass acceleration [m/s$^2$]", "fig3_sma.png"),
    ("sd", "Suspension deflection [m]", "fig4_sd.png"),
    ("td", "Tyre deflection [m]", "fig5_td.png"),
    ("u", "Actuator force u [N]", "fig6_u.png"),
)
#: (label, matplotlib style, {signal key: (N,) array}); missing keys are not drawn.
Curve = tuple[str, Mapping[str, object], Mapping[str, FloatArray]]
#: (label, colour, [(start [s], end [s]), ...], (bottom, top) as fractions of the panel's
#: height): intervals shaded on every panel, e.g. an outage (full height) or one
#: channel's dropped packets (a band).
Shading = tuple[str, str, Sequence[tuple[float, float]], tuple[float, float]]


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_panels(path: Path, t: RealArray, curves: Sequence[Curve], title: str,
                keys: Sequence[str] = ("sma", "sd", "td", "u"), *,
                shading: Sequence[Shading] = (),
                residual: tuple[str, Mapping[str, FloatArray]] | None = None) -> Path:
    """One figure, one panel per signal key, every curve that has the key.

    ``shading`` is drawn behind the curves of every panel; ``residual`` (y label,
    {name: (N,) array}) adds a last panel of difference curves.
    """
    panels = [p for p in PANELS if p[0] in keys]
    rows = len(panels) + (residual is not None)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.5 * rows + 0.5 + 0.3 * bool(shading)),
                             sharex=True, squeeze=False)
    for ax, (key, label, _) in zip(axes[:, 0], panels, strict=False):
        for name, style, data in curves:
            if key in data:
                ax.plot(t, data[key], label=name, **style)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    if residual is not None:
        ax = axes[-1, 0]
        for i, (name, values) in enumerate(residual[1].items()):
            ax.plot(t, values, label=name, lw=0.9, color=f"C{i + 2}")
        ax.set_ylabel(residual[0], fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=len(residual[1]))
    for label, colour, spans, (bottom, top) in shading:
        boxes = [[(a, bottom), (b, bottom), (b, top), (a, top)] for a, b in spans]
        for ax in axes[:, 0]:  # one collection a kind: x in data, y in panel fractions
            ax.add_collection(PolyCollection(
                boxes, facecolors=colour, alpha=0.25, linewidths=0, zorder=0,
                transform=ax.get_xaxis_transform(), label=label if ax is axes[0, 0] else None))
    axes[0, 0].legend(loc="lower center", bbox_to_anchor=(0.5, 1.02), fontsize=7, ncol=4,
                      frameon=False)
    fig.suptitle(title, fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)


def plot_comparison(out_dir: Path, t: RealArray, closed: Mapping[str, FloatArray],
                    open_loop: Mapping[str, FloatArray], title: str) -> list[Path]:
    """One PNG per signal plus ``overview.png``: closed loop against the passive suspension."""
    curves: list[Curve] = [
        ("open loop (passive)", {"color": "0.6", "lw": 1.0}, open_loop),
        ("closed loop", {"color": "C0", "lw": 1.0}, closed),
    ]
    written = [plot_panels(out_dir / fname, t, curves, title, keys=(key,))
               for key, _, fname in PANELS]
    return [*written, plot_panels(out_dir / "overview.png", t, curves, title)]


def plot_histograms(path: Path, histograms: Mapping[str, tuple[Sequence[float], Sequence[int]]],
                    title: str, limits_ms: Mapping[str, float] | None = None) -> Path:
    """Timing histograms on a log time axis, one panel each: {label: (edges [ms], counts)}.

    ``limits_ms`` draws a vertical line per label (e.g. the deadline T/2).
    """
    fig, axes = plt.subplots(len(histograms), 1, figsize=(9, 1.9 * len(histograms) + 0.6),
                             sharex=True, squeeze=False)
    for ax, (label, (edges, counts)) in zip(axes[:, 0], histograms.items(), strict=True):
        left = [max(e, 1e-3) for e in edges[:-1]]  # the [0, 1 us) bin drawn at 1 us
        ax.bar(left, counts, width=[r - lo for lo, r in zip(left, edges[1:], strict=True)],
               align="edge", color="C0", edgecolor="C0")
        if limits_ms and label in limits_ms:
            ax.axvline(limits_ms[label], color="C3", lw=1.0, ls="--", label="limit")
            ax.legend(loc="upper right", fontsize=7)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylabel("count", fontsize=8)
        ax.set_title(f"{label}: {sum(counts)} samples", fontsize=8, loc="left")
        ax.grid(True, alpha=0.3)
    axes[0, 0].figure.suptitle(title, fontsize=9)
    axes[-1, 0].set_xlabel("time [ms]")
    return _save(fig, path)
