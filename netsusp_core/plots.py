"""PNG plots for the CLI (the paper's Figures 3-6 layout).  Writes files, prints nothing."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from netsusp_core.types import FloatArray  # noqa: E402

__all__ = ["plot_comparison"]

_PANELS = (
    ("sma", "Sprung-mass acceleration [m/s$^2$]", "fig3_sma.png"),
    ("sd", "Suspension deflection [m]", "fig4_sd.png"),
    ("td", "Tyre deflection [m]", "fig5_td.png"),
    ("u", "Actuator force u [N]", "fig6_u.png"),
)


def plot_comparison(
    out_dir: Path,
    t: FloatArray,
    closed: dict[str, FloatArray],
    open_loop: dict[str, FloatArray],
    title: str,
) -> list[Path]:
    """One PNG per signal plus an overview; ``closed``/``open_loop`` map sma/sd/td/u to (N,)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    fig_all, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for ax_all, (key, label, fname) in zip(axes, _PANELS, strict=True):
        fig, ax = plt.subplots(figsize=(8, 3.2))
        for a in (ax, ax_all):
            if key in open_loop:
                a.plot(t, open_loop[key], color="0.6", lw=1.0, label="open loop (passive)")
            a.plot(t, closed[key], color="C0", lw=1.0, label="closed loop")
            a.set_ylabel(label)
            a.grid(True, alpha=0.3)
        ax.set_xlabel("t [s]")
        ax.set_title(title, fontsize=9)
        ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel("t [s]")
    fig_all.tight_layout()
    path = out_dir / "overview.png"
    fig_all.savefig(path, dpi=110)
    plt.close(fig_all)
    written.append(path)
    return written
