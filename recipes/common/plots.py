"""The learning curve of a run, from its ``episodes.csv``: as a figure and as a table."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

# Paper: success and return curves smoothed over a sliding window of 10 episodes.
WINDOW = 10


def sliding_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean over the last ``window`` values (fewer at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, dtype=float), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def read_episodes(run_dir: Path) -> list[dict]:
    with (Path(run_dir) / "episodes.csv").open() as f:
        return list(csv.DictReader(f))


def plot_learning_curve(run_dir: Path, random_episodes: int = 0, window: int = WINDOW) -> Path:
    """:func:`learning_curve_figure` of the run, saved as ``learning_curve.png`` in it."""
    import matplotlib.pyplot as plt

    fig = learning_curve_figure(run_dir, random_episodes, window)
    out = Path(run_dir) / "learning_curve.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def learning_curve_figure(run_dir: Path, random_episodes: int = 0, window: int = WINDOW):
    """Episode return and success, raw and over a sliding window, and the evaluations.

    Episodes on integer ticks; a dashed line where the ``random_episodes`` (the first ones,
    which act at random) end; the evaluation episodes' mean return and success rate as
    points at the episode they followed, where the run evaluated.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    rows = read_episodes(run_dir)
    ep = np.array([int(r["episode"]) for r in rows])
    ret = np.array([float(r["return"]) for r in rows])
    success = np.array([float(r["success"]) for r in rows])
    evaluated = [r for r in rows if r.get("eval/return", "") != ""]
    eval_ep = [int(r["episode"]) for r in evaluated]
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    ax1.plot(ep, ret, alpha=0.3, label="episode")
    ax1.plot(ep, sliding_mean(ret, window), label=f"{window}-episode mean")
    ax2.plot(ep, sliding_mean(success, window), label=f"{window}-episode mean")
    if evaluated:
        ax1.plot(eval_ep, [float(r["eval/return"]) for r in evaluated], "o", label="evaluation")
        ax2.plot(eval_ep, [float(r["eval/success"]) for r in evaluated], "o", label="evaluation")
    ax1.set_ylabel("return")
    ax2.set_ylabel("success rate")
    ax2.set_xlabel("episode")
    ax2.set_ylim(-0.05, 1.05)
    ax2.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in (ax1, ax2):
        if len(ep) and 0 < random_episodes <= ep.max():
            ax.axvline(random_episodes - 0.5, color="k", ls="--", lw=0.8, label="random before")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(Path(run_dir).parent.name + " / " + Path(run_dir).name)
    fig.tight_layout()
    return fig


def learning_curve_table(run_dir: Path, block: int = WINDOW) -> str:
    """The learning curve as text: mean return and success rate per block of episodes."""
    rows = read_episodes(run_dir)
    lines = ["episodes   mean return   success rate"]
    for start in range(0, len(rows), block):
        chunk = rows[start : start + block]
        ret = np.mean([float(r["return"]) for r in chunk])
        success = np.mean([float(r["success"]) for r in chunk])
        lines.append(f"{start:4d}-{start + len(chunk) - 1:<4d}  {ret:11.2f}   {success:12.0%}")
    return "\n".join(lines)
