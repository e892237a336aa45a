"""Does each episode's world model predict the next episode? Replays a run's buffer in order.

    python -m recipes.airl.prequential runs/airl/PushBall-dense/seed1
    python -m recipes.airl.prequential RUN --set world_model.reset_each_episode=true

The models are fitted as the AIRL recipe fits them between episodes (its ``world_model.*``
under the run's config, with ``--set`` overrides), on the run's own transitions, episode by
episode: before episode ``k`` they see episodes ``0 .. k-1``, then they are scored on episode
``k``, which they have not seen (prequential evaluation). The data is the run's, so every
variant is scored on the same transitions; what it cannot show is how a variant would have
steered the run. Scores, in metres of the object's plane position (push tasks):

- ``open_loop_m``: the episode's own actions imagined from its first state (member means, no
  noise): the distance between the imagined and the real object position, mean over steps.
  This is what the planner's extrinsic value rests on.
- ``push_ratio``: median of predicted / real object displacement over the episode's
  transitions in which the object moved more than 2 cm.
- ``forward_push_x``: the object's plane x after 10 imagined decisions of full forward action
  from the episode's first state (the real env: 0.73-0.74 from 0.32).
- ``start_y``: the episode's lateral start y0; the summary gives ``open_loop_m`` by |y0| in
  thirds of its range (a start far to the side needs a diagonal push).

Prints one JSON object per scored episode and a summary over windows of episodes at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from recipes.airl.builders import (
    episode_fit_settings,
    load_run,
    make_loss_module,
    make_reflection,
    make_replay_buffer,
    make_world_model,
    moved_sample_weights,
)
from recipes.airl.diagnose import OBJECT_X, PUSHED_M
from recipes.airl.starts import OBJECT_Y, THIRDS, mean_by_bin
from recipes.common.envs import episode_frames, make_env
from torchrl_airl.trainers import fit_world_model

OBJECT_XY = [OBJECT_X, OBJECT_X + 1]  # the object's plane x, y in the push tasks
# Ten decisions of full forward push from a reset state end with the ball at x 0.73-0.74 in
# the real env whatever the start y (diagnose.py's forward_push; docs/method.md, "Recommended
# settings").
FORWARD_DECISIONS = 10


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--set", nargs="*", default=[], help="config overrides (dotlist)")
    parser.add_argument("--episodes", type=int, default=None, help="score up to this episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--window", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(1)

    cfg, state, stored = load_run(args.run_dir)
    cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(args.set))
    loc, scale = state["obs_loc"], state["obs_scale"]
    env = make_env(cfg.env, 0, loc, scale)
    steps = episode_frames(env, cfg.env.action_repeat)
    data = stored[: len(stored)]
    n_episodes = data.shape[0] // steps
    last = min(n_episodes, args.episodes or n_episodes)

    torch.manual_seed(args.seed)
    ensemble, reward_model = make_world_model(cfg, env)
    generator = torch.Generator().manual_seed(args.seed)
    act_dim = env.action_spec.shape[-1]
    reflection = make_reflection(cfg, env)
    env.close()
    loss = make_loss_module(cfg, ensemble, reward_model, generator)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.world_model.lr)
    buffer = make_replay_buffer(cfg)
    buffer.extend(data[: cfg.collector.seed_episodes * steps])
    xy_scale = scale[OBJECT_XY]
    rows = []
    for k in range(cfg.collector.seed_episodes, last):
        t0 = time.perf_counter()
        fit_world_model(
            loss,
            buffer,
            optimizer=optimizer,
            generator=generator,
            sample_weights=moved_sample_weights(cfg, buffer, scale),
            augment=reflection,
            **episode_fit_settings(cfg, k - cfg.collector.seed_episodes),
        )
        fit_s = time.perf_counter() - t0
        episode = data[k * steps : (k + 1) * steps]
        row = {"episode": k, "fit_s": round(fit_s, 2), **score(ensemble, episode, xy_scale)}
        y0 = episode["observation"][0, OBJECT_Y] * scale[OBJECT_Y] + loc[OBJECT_Y]
        row["start_y"] = round(y0.item(), 4)
        row["forward_push_x"] = forward_push(ensemble, episode, scale, loc, act_dim)
        rows.append(row)
        print(json.dumps(rows[-1]), flush=True)
        buffer.extend(episode)

    summary = {"run_dir": str(args.run_dir), "set": args.set, "windows": []}
    for start in range(cfg.collector.seed_episodes, last, args.window):
        chunk = [r for r in rows if start <= r["episode"] < start + args.window]
        ratios = [r["push_ratio"] for r in chunk if r["push_ratio"] is not None]
        summary["windows"].append(
            {
                "episodes": [start, chunk[-1]["episode"]],
                "open_loop_m": round(sum(r["open_loop_m"] for r in chunk) / len(chunk), 4),
                "push_ratio": round(sorted(ratios)[len(ratios) // 2], 3) if ratios else None,
                "forward_push_x": round(sum(r["forward_push_x"] for r in chunk) / len(chunk), 3),
            }
        )
    summary["open_loop_m"] = round(sum(r["open_loop_m"] for r in rows) / len(rows), 4)
    # The start's |y0| in thirds: side starts push diagonally.
    summary["open_loop_m_by_start"] = mean_by_bin(
        torch.tensor([r["start_y"] for r in rows]),
        torch.tensor([r["open_loop_m"] for r in rows]),
        THIRDS,
        "open_loop_m",
        digits=4,
    )
    summary["fit_s"] = round(sum(r["fit_s"] for r in rows), 1)
    print(json.dumps(summary))


@torch.no_grad()
def forward_push(ensemble, episode: TensorDict, scale, loc, act_dim: int) -> float:
    """The object's x after FORWARD_DECISIONS of full forward action from the episode's start."""
    action = torch.zeros(1, FORWARD_DECISIONS, act_dim)
    action[..., 0] = 1.0
    states = ensemble.imagine(episode["observation"][:1], action, sample=False).states
    end = states[:, 0, -1].mean(0) * scale + loc
    return round(end[OBJECT_X].item(), 3)


@torch.no_grad()
def score(ensemble, episode: TensorDict, xy_scale: torch.Tensor) -> dict:
    obs, nxt = episode["observation"], episode["next", "observation"]
    # [E, 1, H+1, D]: the episode's actions from its first state, member means.
    states = ensemble.imagine(obs[:1], episode["action"].unsqueeze(0), sample=False).states
    imagined = states[:, 0, 1:, OBJECT_XY].mean(0) * xy_scale  # [H, 2]
    real = nxt[:, OBJECT_XY] * xy_scale
    open_loop = (imagined - real).norm(dim=-1).mean().item()
    moved = (nxt - obs)[:, OBJECT_X] * xy_scale[0]
    pushed = moved > PUSHED_M
    ratio = None
    if pushed.any():
        mean, _ = ensemble.predict_next(obs[pushed], episode["action"][pushed])
        predicted = (mean.mean(0) - obs[pushed])[:, OBJECT_X] * xy_scale[0]
        ratio = round((predicted / moved[pushed]).median().item(), 3)
    return {"open_loop_m": round(open_loop, 4), "push_ratio": ratio, "pushed": int(pushed.sum())}


if __name__ == "__main__":
    main()
