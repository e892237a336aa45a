"""Which starts does a run fail? Success by the start's lateral position, from run folders.

    python -m recipes.airl.starts runs/airl/PushBall-dense/seed0 runs/airl/PushBall-dense/seed1
    python -m recipes.airl.starts RUN ... --after 40 --edges 0 0.13 0.27 0.4
    python -m recipes.airl.starts RUN ... --after 50 --ends

The push tasks start the tool and the object at one lateral position y0 ~ U(-0.4, 0.4) m, and
the goal region spans |y| <= 0.1 (envs/push.py): a start far to the side needs a diagonal push.
Each episode's y0 is read back from the run's replay buffer (the object's y in its first
observation, un-normalised with the run's own ``obs_loc`` and ``obs_scale``) and its success
from ``episodes.csv``. Episodes from ``--after`` on (the skill, not the exploration) are binned
by |y0| at ``--edges`` (metres; the default splits U(-0.4, 0.4) into thirds).

Prints one JSON object: per run and pooled over the runs, the episodes, the success rate and
the fraction of episodes whose object moved at all (1 cm or more from its start) in each bin;
``--plot PATH`` also draws the success rates (bars: pooled, dots: each run).

``--ends``: how the episodes of the last bin (the far starts) ended. Per episode, where the
object really came to rest, where the run's last checkpoint imagines it from the episode's real
start and actions (open loop, the members' mean rollout), how far the rest is from the goal
region, and the episode's logged ``charts/extrinsic`` and ``charts/info_gain`` (the chosen
plans' means); per run, their medians by outcome and the failures within ``NEAR_GOAL_M`` of
the region.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import torch

from recipes.airl.builders import load_run, make_loss_module, make_world_model
from recipes.airl.diagnose import OBJECT_X
from recipes.common.envs import make_env
from tactile_airl_envs.push import GOAL_X, GOAL_Y

OBJECT_Y = OBJECT_X + 1  # state index of the object's plane y in the push tasks


def stored_episodes(data) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each stored episode's first and last transition index, and whether it ends done: when
    an episode ends early (the object fell off the slope) its collector batch runs on into a
    reset that is stored but never logged as an episode
    (:func:`recipes.common.evaluation.episode_outcome`), and only those that end done are."""
    first = torch.nonzero(data["step_count"].squeeze(-1) == 0).squeeze(-1)
    last = torch.cat([first[1:], torch.tensor([len(data)])]) - 1
    return first, last, data["next", "done"].squeeze(-1)[last]


def check_one_start_per_episode(run_dir: Path, starts: int, logged: int) -> None:
    if starts != logged:
        raise ValueError(
            f"{run_dir}: the replay buffer holds {starts} episode starts but episodes.csv "
            f"logs {logged} episodes; this script needs one start per logged episode"
        )


def read_episodes(run_dir: Path) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every episode's first observation in env units ``[episodes, obs_dim]``, its success,
    and how far its object got from where it started (the largest plane distance over the
    episode's steps, metres).

    A start whose steps do not end done is skipped (:func:`stored_episodes`). Fails with a
    message when the buffer still does not hold one start per logged episode (a buffer that
    wrapped around).
    """
    _, state, buffer = load_run(run_dir)
    data = buffer[:]
    first, _, finished = stored_episodes(data)
    scale, loc = state["obs_scale"], state["obs_loc"]
    first_obs = data["observation"][first] * scale + loc  # [episodes stored, obs_dim]
    starts = first_obs[finished]
    after = data["next", "observation"] * scale + loc  # [T, obs_dim]
    episode = torch.cumsum(data["step_count"].squeeze(-1) == 0, 0) - 1  # [T]
    start_xy = first_obs[:, OBJECT_X : OBJECT_Y + 1]
    away = (after[:, OBJECT_X : OBJECT_Y + 1] - start_xy[episode]).norm(dim=-1)  # [T]
    farthest = torch.zeros(len(first)).scatter_reduce(0, episode, away, "amax")[finished]
    with (run_dir / "episodes.csv").open() as f:
        success = torch.tensor([int(row["success"]) for row in csv.DictReader(f)])
    check_one_start_per_episode(run_dir, len(starts), len(success))
    return starts, success, farthest


def start_positions(run_dir: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """Every episode's first observation in env units ``[episodes, obs_dim]``, and its success
    (:func:`read_episodes`)."""
    starts, success, _ = read_episodes(run_dir)
    return starts, success


# |y0| of U(-0.4, 0.4) in thirds, the last one inclusive (metres).
THIRDS = [0.0, 0.4 / 3, 0.8 / 3, 0.4 + 1e-6]


def mean_by_bin(
    y0: torch.Tensor, values: torch.Tensor, edges: list[float], name: str, digits: int = 3
) -> list[dict]:
    """The mean of ``values`` over the episodes whose start ``|y0|`` lies in each bin."""
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (y0.abs() >= lo) & (y0.abs() < hi)
        n = int(inside.sum())
        mean = round(values[inside].float().mean().item(), digits) if n else None
        rows.append({"abs_y0": [round(lo, 3), round(hi, 3)], "episodes": n, name: mean})
    return rows


def success_by_bin(y0: torch.Tensor, success: torch.Tensor, edges: list[float]) -> list[dict]:
    return mean_by_bin(y0, success, edges, "success")


# An object that got this far from its start was pushed (metres; the ball coasts 1-2 cm).
MOVED_M = 0.01


def outcome_by_bin(y0, success, farthest, edges: list[float]) -> list[dict]:
    """Per bin of ``|y0|``: the episodes, their success rate, and the fraction whose object
    moved at all (:data:`MOVED_M`): a start the planner never pushes from is not a failed push."""
    rows = success_by_bin(y0, success, edges)
    moved = mean_by_bin(y0, farthest >= MOVED_M, edges, "moved")
    return [{**row, "moved": m["moved"]} for row, m in zip(rows, moved, strict=True)]


# A rest this close to the goal region (metres) is a push that nearly landed.
NEAR_GOAL_M = 0.025


def to_goal_region(xy: torch.Tensor) -> torch.Tensor:
    """``[..., 2] -> [...]``: the plane distance from ``xy`` to the goal region (0 inside)."""
    dx = (GOAL_X[0] - xy[..., 0]).clamp_min(0) + (xy[..., 0] - GOAL_X[1]).clamp_min(0)
    dy = (GOAL_Y[0] - xy[..., 1]).clamp_min(0) + (xy[..., 1] - GOAL_Y[1]).clamp_min(0)
    return torch.hypot(dx, dy)


def far_ends(run_dir: Path, after: int, lo: float) -> dict:
    """``--ends`` for one run: the episodes from ``after`` whose start has ``|y0| >= lo``."""
    cfg, state, buffer = load_run(run_dir)
    loc, scale = state["obs_loc"], state["obs_scale"]
    env = make_env(cfg.env, 0, loc, scale)
    try:
        ensemble, reward_model = make_world_model(cfg, env)
    finally:
        env.close()
    make_loss_module(cfg, ensemble, reward_model, torch.Generator()).load_state_dict(state["loss"])
    data = buffer[:]
    first, last, finished = stored_episodes(data)
    bounds = list(zip(first[finished].tolist(), (last[finished] + 1).tolist(), strict=True))
    with (run_dir / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    check_one_start_per_episode(run_dir, len(bounds), len(rows))
    xy = slice(OBJECT_X, OBJECT_Y + 1)
    episodes = []
    for i, (a, b) in enumerate(bounds):
        start = data["observation"][a]
        y0 = float(start[OBJECT_Y] * scale[OBJECT_Y] + loc[OBJECT_Y])
        if i < after or abs(y0) < lo:
            continue
        with torch.no_grad():  # [E, 1, T + 1, D]
            states = ensemble.imagine(start[None], data["action"][a:b][None], sample=False).states
        imagined = (states[:, 0, -1] * scale + loc)[:, xy].mean(0)
        end = (data["next", "observation"][b - 1] * scale + loc)[xy]
        episodes.append(
            {
                "episode": i + 1,
                "y0": round(y0, 3),
                "success": int(rows[i]["success"]),
                "end": [round(v, 3) for v in end.tolist()],
                "imagined_end": [round(v, 3) for v in imagined.tolist()],
                "imagined_error_m": round((imagined - end).norm().item(), 3),
                "to_goal_region_m": round(to_goal_region(end).item(), 3),
                "extrinsic": float(rows[i]["charts/extrinsic"] or "nan"),
                "info_gain": float(rows[i]["charts/info_gain"] or "nan"),
            }
        )

    def median(key: str, outcome: int | None = None) -> float | None:
        v = [e[key] for e in episodes if outcome is None or e["success"] == outcome]
        return round(float(torch.tensor(v).median()), 3) if v else None

    failures = [e for e in episodes if not e["success"]]
    return {
        "episodes": len(episodes),
        "failures": len(failures),
        "failures_near_goal": sum(e["to_goal_region_m"] <= NEAR_GOAL_M for e in failures),
        "imagined_error_m": median("imagined_error_m"),
        "extrinsic": {"success": median("extrinsic", 1), "failure": median("extrinsic", 0)},
        "info_gain": {"success": median("info_gain", 1), "failure": median("info_gain", 0)},
        "per_episode": episodes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", type=Path, nargs="+")
    parser.add_argument("--after", type=int, default=40, help="first episode counted")
    parser.add_argument("--edges", type=float, nargs="+", default=THIRDS)
    parser.add_argument("--plot", type=Path, default=None, help="PNG of the success rates")
    parser.add_argument("--title", default=None)
    parser.add_argument(
        "--ends", action="store_true", help="how the last bin's episodes ended (model imagined)"
    )
    args = parser.parse_args()
    if len(args.edges) < 2 or sorted(args.edges) != args.edges:
        parser.error(f"--edges must be at least two increasing values, got {args.edges}")

    report = {"after": args.after, "runs": {}}
    pooled = []
    for run_dir in args.run_dirs:
        starts, success, farthest = read_episodes(run_dir)
        y0 = starts[args.after :, OBJECT_Y]
        kept = (y0, success[args.after :], farthest[args.after :])
        report["runs"][str(run_dir)] = outcome_by_bin(*kept, args.edges)
        pooled.append(kept)
    report["pooled"] = outcome_by_bin(
        *(torch.cat(p) for p in zip(*pooled, strict=True)), args.edges
    )
    if args.ends:
        report["ends"] = {str(r): far_ends(r, args.after, args.edges[-2]) for r in args.run_dirs}
    print(json.dumps(report))
    if args.plot is not None:
        plot(report, args.plot, args.title)


def plot(report: dict, path: Path, title: str | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = report["pooled"]
    labels = [f"{lo:.2f}-{hi:.2f} m" for lo, hi in (b["abs_y0"] for b in bins)]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.bar(labels, [b["success"] or 0.0 for b in bins], color="tab:blue", alpha=0.6, label="pooled")
    for k, rows in enumerate(report["runs"].values()):
        rates = [float("nan") if r["success"] is None else r["success"] for r in rows]
        ax.plot(labels, rates, "o", color="k", ms=4, label="each run" if k == 0 else None)
    for i, b in enumerate(bins):
        ax.annotate(f"n={b['episodes']}", (i, 0.02), ha="center", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("|y0|: the start's lateral distance from the centre line")
    ax.set_ylabel(f"success rate, episodes {report['after']}+")
    ax.set_title(title or "success by start position")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
