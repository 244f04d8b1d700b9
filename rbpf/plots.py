"""Figures for a user: the relation errors of a trajectory (``rbpf eval --plot``).

matplotlib (Agg, no display) draws them; written atomically like every output."""

from __future__ import annotations

import numpy as np

from rbpf.outputs import atomic_open

WORST = 5       # relations marked by name


def relation_plot(path, t1, t2, te, re, summary: dict, title: str = "") -> str:
    """A PNG at ``path``: each relation's translational and rotational error against the time of its later
    scan (seconds from the first), the mean as a dashed line, the ``WORST`` largest translational errors
    circled and listed with their stamps, and a histogram of the translational errors. Returns the figure's title
    (the figures in it are ``summary``'s, as ``rbpf eval`` prints them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = np.nanmin(np.concatenate([t1, t2])) if t1.size else 0.0
    later = np.fmax(t1, t2) - t0
    head = (f"{summary['matched']} relations: translation {summary['trans_mean']:.4f} +- {summary['trans_std']:.4f} m,"
            f" rotation {summary['rot_mean']:.4f} +- {summary['rot_std']:.4f} deg")
    full = f"{title}\n{head}" if title else head
    fig, axes = plt.subplots(3, 1, figsize=(12, 9), constrained_layout=True)
    ax = axes[0]
    ax.scatter(later, te, s=4, c="tab:blue", label="relation")
    ax.axhline(summary["trans_mean"], ls="--", c="k", lw=1, label=f"mean {summary['trans_mean']:.4f} m")
    worst = np.argsort(-te)[:WORST]
    ax.scatter(later[worst], te[worst], s=30, facecolors="none", edgecolors="tab:red", label=f"worst {WORST}")
    listing = "\n".join(f"{t1[k]:.6f} -> {t2[k]:.6f}: {te[k]:.3f} m, {re[k]:.2f} deg" for k in worst)
    ax.set_ylabel("translational error (m)")
    ax.set_xlabel("time of the later scan (s from the first)")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[1]
    ax.scatter(later, re, s=4, c="tab:green", label="relation")
    ax.axhline(summary["rot_mean"], ls="--", c="k", lw=1, label=f"mean {summary['rot_mean']:.4f} deg")
    ax.set_ylabel("rotational error (deg)")
    ax.set_xlabel("time of the later scan (s from the first)")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[2]
    ax.hist(te, bins=60, color="tab:blue")
    ax.axvline(summary["trans_mean"], ls="--", c="k", lw=1)
    ax.set_xlabel("translational error (m)")
    ax.set_ylabel("relations")
    ax.text(0.995, 0.95, "worst (relation stamps):\n" + listing, transform=ax.transAxes, ha="right", va="top",
            fontsize=7, family="monospace", bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"})
    fig.suptitle(full, fontsize=11)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
    return full
