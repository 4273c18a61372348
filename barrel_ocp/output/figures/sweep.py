"""Figures of a sweep: the distribution of the peak and RMS error per speed and hull (CDFs)
and each metric against every axis with more than one value and every spread parameter."""
from __future__ import annotations

import numpy as np

from .base import plt

#: (metric column, axis label) of the figures.
SHOWN = (("peak_mrad", "peak error [mrad]"), ("rms_mrad", "RMS error [mrad]"))


def distribution(res):
    """Empirical CDFs of the peak and RMS error, one line per speed and hull."""
    cols = res.table()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    groups = sorted({(s, h) for s, h in zip(cols["speed_kmh"], cols["hull"])})
    for ax, (k, label) in zip(axs, SHOWN):
        for s, h in groups:
            x = np.sort(cols[k][(cols["speed_kmh"] == s) & (cols["hull"] == h) & np.isfinite(cols[k])])
            if len(x):
                ax.step(x, np.arange(1, len(x) + 1) / len(x), where="post",
                        label=f"{s:g} km/h, {h} ({len(x)})")
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of cases")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"sweep {res.spec.path}: {int(np.isfinite(cols['rms_mrad']).sum())} cases")
    return fig


def against(res, name):
    """The peak and RMS error against the axis or spread parameter `name`."""
    cols = res.table()
    x = cols[name]
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (k, label) in zip(axs, SHOWN):
        if x.dtype.kind in "US":
            vals = sorted(set(x))
            ax.boxplot([cols[k][(x == v) & np.isfinite(cols[k])] for v in vals])
            ax.set_xticks(range(1, len(vals) + 1), vals, rotation=20, fontsize=8)
        else:
            ax.plot(x, cols[k], ".", alpha=0.6)
        ax.set_xlabel(name)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    return fig


def figures(res) -> dict:
    """{'distribution', 'vs_<name>'...}: matplotlib Figures."""
    out = {"distribution": distribution(res)}
    names = [k for k, v in res.spec.axes.items() if len(v) > 1] + list(res.spec.spread)
    for n in names:
        out[f"vs_{n}"] = against(res, n)
    return out
