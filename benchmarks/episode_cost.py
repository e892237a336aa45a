"""What one AIRL episode costs early and late in a run: the fit and the planned episode.

Builds the AIRL recipe's env, world model, loss, reflection and planner from its config (with
``--overrides``), collects ``max(--episodes)`` episodes with random actions on the real env,
then, in alternating rounds, for each data size in ``--episodes`` (the replay buffer's first
that many episodes): one between-episode fit (``fit_world_model`` with the recipe's settings,
``world_model.max_steps`` gradient steps) and one planned episode (the recipe's collector
and planner). The models keep training across the fits, as in a run. One torch thread.

Prints ONE JSON object: per data size the median ``fit_s`` and ``act_s`` over ``--repeats``
rounds, the training windows the fit drew from, and ``ratio_fit`` / ``ratio_act``, each size's
median over the smallest size's: what ``time/fit_s`` and ``time/act_s`` of a run would show
between those episodes at a constant machine load, measured side by side.

Usage: ``python benchmarks/episode_cost.py [--episodes 5 75] [--repeats 3]
[--overrides world_model.batch_size=64 ...]``.
"""

# ruff: noqa: E402  (the recipes are imported after their root is on sys.path)
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the recipes are run from the repository root, not installed

import torch
from hydra import compose, initialize_config_dir
from torchrl.modules import RandomPolicy

from recipes.airl.builders import (
    episode_fit_settings,
    make_loss_module,
    make_planner,
    make_reflection,
    make_world_model,
)
from recipes.airl.train import PART_KEYS
from recipes.common.envs import episode_frames, make_collector, make_env, resolve_parts
from torchrl_airl.trainers import fit_world_model

CONFIG_DIR = ROOT / "recipes" / "airl"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, nargs="+", default=[5, 75])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--overrides", nargs="*", default=[])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if any(e < 1 for e in args.episodes):
        parser.error(f"--episodes must be >= 1, got {args.episodes}")

    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"seed={args.seed}", *args.overrides])
    resolve_parts(cfg, PART_KEYS)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    env = make_env(cfg.env, args.seed)
    frames = episode_frames(env, cfg.env.action_repeat)
    ensemble, reward_model = make_world_model(cfg, env)
    generator = torch.Generator().manual_seed(args.seed)
    loss = make_loss_module(cfg, ensemble, reward_model, generator)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.world_model.lr)
    reflection = make_reflection(cfg, env)
    planner = make_planner(cfg, env, ensemble, reward_model, args.seed)

    random_collector = make_collector(env, RandomPolicy(env.action_spec), frames)
    batches = []
    for _ in range(max(args.episodes)):
        env.set_seed(args.seed + len(batches))
        batches.append(next(iter(random_collector)).reshape(-1))
    data = torch.cat(batches)
    planner_collector = make_collector(env, planner, frames)
    settings = episode_fit_settings(cfg, 1)

    fit_s = {e: [] for e in args.episodes}
    act_s = {e: [] for e in args.episodes}
    steps = {}
    for _ in range(args.repeats):
        for episodes in args.episodes:
            start = time.perf_counter()
            info = fit_world_model(
                loss,
                data[: episodes * frames],
                optimizer=optimizer,
                generator=generator,
                augment=reflection,
                **settings,
            )
            fit_s[episodes].append(time.perf_counter() - start)
            steps[episodes] = info["steps"]
            planner.reset()
            start = time.perf_counter()
            with torch.no_grad():
                next(iter(planner_collector))
            act_s[episodes].append(time.perf_counter() - start)
    first = args.episodes[0]
    fit = {e: statistics.median(v) for e, v in fit_s.items()}
    act = {e: statistics.median(v) for e, v in act_s.items()}
    print(
        json.dumps(
            {
                "overrides": args.overrides,
                "batch_size": cfg.world_model.batch_size,
                "max_steps": cfg.world_model.max_steps,
                "decisions_per_episode": frames,
                "repeats": args.repeats,
                "per_episodes": {
                    e: {
                        "fit_s": round(fit[e], 3),
                        "act_s": round(act[e], 3),
                        "fit_steps": steps[e],
                        "ratio_fit": round(fit[e] / fit[first], 3),
                        "ratio_act": round(act[e] / act[first], 3),
                    }
                    for e in args.episodes
                },
            },
            indent=1,
        )
    )
    random_collector.shutdown()
    planner_collector.shutdown()
    env.close()


if __name__ == "__main__":
    main()
