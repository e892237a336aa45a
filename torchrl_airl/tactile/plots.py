"""A plot of the tactile features over a recording, one panel per feature."""

from __future__ import annotations

import numpy as np

from torchrl_airl.tactile.features import ALL_FEATURES

__all__ = ["plot_features"]


def plot_features(rows: np.ndarray, path, fps: float = 0.0, title: str = "") -> None:
    """Save a plot of the :data:`ALL_FEATURES` over a recording (one panel each)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(rows)) / fps if fps > 0 else np.arange(len(rows))
    fig, axes = plt.subplots(len(ALL_FEATURES), 1, sharex=True, figsize=(8, 10))
    for k, (ax, name) in enumerate(zip(axes, ALL_FEATURES, strict=True)):
        ax.plot(t, rows[:, k], lw=1.2)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]" if fps > 0 else "frame")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
