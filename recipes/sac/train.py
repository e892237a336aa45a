"""SAC on the Tactile-AIRL tasks: TorchRL's SACLoss and SoftUpdate, the baseline of the paper.

Run from the repository root:

    python -m recipes.sac.train env.name=PushBall env.kwargs.reward_type=sparse seed=1
    python -m recipes.sac.train resume=true ...       # continue a killed run from its checkpoint

Reads top to bottom: env, networks, loss, optimisers, buffer, then one episode per iteration:
collect, store, update, log, evaluate, checkpoint.
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import RandomPolicy

from recipes.common.checks import COMMON_RULES, check_config, is_int, warn_if_all_random
from recipes.common.envs import episode_frames, make_collector, make_env, resolve_config_parts
from recipes.common.evaluation import episode_outcome, evaluate
from recipes.common.log import EpisodeLog, episode_bar
from recipes.common.run import (
    finish_run,
    open_run,
    record_start,
    refusals_leave_no_folder,
    run_folder,
    save_checkpoint,
)
from recipes.common.seeding import episode_seed, eval_seed, rng_state, set_rng_state, set_seed
from recipes.common.timing import Timer
from recipes.sac.builders import (
    ACTIVATIONS,
    make_loss_module,
    make_optimizers,
    make_replay_buffer,
    make_sac_agent,
)

RULES = {
    **COMMON_RULES,
    "collector.init_random_episodes": (is_int(0), "an integer >= 0"),
    "network.activation": (lambda v: v in ACTIVATIONS, f"one of {sorted(ACTIVATIONS)}"),
}


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_dir = run_folder(cfg)
    with refusals_leave_no_folder(run_dir):
        check_config(cfg, RULES)
        resolve_config_parts(cfg)
        buffer = make_replay_buffer(cfg)
        lock, state = open_run(cfg, run_dir, buffer)
    warn_if_all_random(cfg, "collector.init_random_episodes", "policy")
    torch.set_num_threads(cfg.threads)
    resume = state is not None
    set_seed(cfg.seed)

    # Env: the same builder as the AIRL recipe; its normalisation is saved with the run.
    norm = (state["obs_loc"], state["obs_scale"]) if resume else (None, None)
    env = make_env(cfg.env, cfg.seed, *norm)
    obs_norm = env.transform[-1]
    frames_per_episode = episode_frames(env, cfg.env.action_repeat)

    # Agent, loss, optimisers, buffer.
    model = make_sac_agent(cfg, env)
    loss, target_updater = make_loss_module(cfg, model)
    actor_opt, critic_opt, alpha_opt = make_optimizers(cfg, loss)
    start_episode, frames, wall = 0, 0, 0.0
    if resume:
        loss.load_state_dict(state["loss"])
        for opt, key in (
            (actor_opt, "actor_opt"),
            (critic_opt, "critic_opt"),
            (alpha_opt, "alpha_opt"),
        ):
            opt.load_state_dict(state[key])
        start_episode, frames, wall = state["episode"], state["frames"], state["wall_s"]
    fields = ["frames", "return", "success", "wall_s", "eval/return", "eval/success"]
    fields += ["losses/actor", "losses/qvalue", "losses/alpha", "charts/alpha"]
    log = EpisodeLog(run_dir, cfg, fields, resume_episode=start_episode if resume else None)
    OmegaConf.save(cfg, run_dir / "config.yaml")
    record_start(run_dir, resume)

    random_collector = make_collector(env, RandomPolicy(env.action_spec), frames_per_episode)
    policy_collector = make_collector(env, model[0], frames_per_episode)
    if resume:
        # Restored after the collectors exist: building one runs its policy once on a fake
        # tensordict, which draws from torch's global generator.
        set_rng_state(state["rng"])
    eval_env = None
    timer = Timer(offset=wall)
    bar = episode_bar(cfg, start_episode, "SAC")
    for episode in bar:
        # Collect one episode.
        env.set_seed(episode_seed(cfg, episode))
        collector = (
            random_collector if episode < cfg.collector.init_random_episodes else policy_collector
        )
        data = next(iter(collector))
        buffer.extend(data.reshape(-1))
        frames += data.numel()

        # Update: utd_ratio gradient steps per collected frame.
        metrics = {}
        if episode + 1 >= cfg.collector.init_random_episodes:
            for _ in range(max(1, int(cfg.optim.utd_ratio * data.numel()))):
                loss_td = loss(buffer.sample())
                actor_opt.zero_grad()
                critic_opt.zero_grad()
                alpha_opt.zero_grad()
                (loss_td["loss_actor"] + loss_td["loss_qvalue"] + loss_td["loss_alpha"]).backward()
                actor_opt.step()
                critic_opt.step()
                alpha_opt.step()
                target_updater.step()
            metrics = {
                "losses/actor": loss_td["loss_actor"].item(),
                "losses/qvalue": loss_td["loss_qvalue"].item(),
                "losses/alpha": loss_td["loss_alpha"].item(),
                "charts/alpha": loss_td["alpha"].item(),
            }

        ep_return, success = episode_outcome(data)
        row = {
            "episode": episode,
            "frames": frames,
            "return": round(ep_return, 4),
            "success": int(success),
            "wall_s": round(timer(), 2),
            **{k: round(v, 5) for k, v in metrics.items()},
        }

        # Evaluation: deterministic actions, with a video of the third-person view.
        if cfg.eval.every and (episode + 1) % cfg.eval.every == 0:
            if eval_env is None:
                eval_env = make_env(
                    cfg.env,
                    cfg.seed + 7,
                    obs_norm.loc.clone(),
                    obs_norm.scale.clone(),
                    from_pixels=True,
                )
            video = run_dir / "videos" / f"eval_{episode + 1:05d}.mp4" if cfg.eval.video else None
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                row["eval/return"], row["eval/success"] = evaluate(
                    eval_env,
                    model[0],
                    cfg.eval.episodes,
                    frames_per_episode,
                    video,
                    seed=eval_seed(cfg, episode),
                )
        log.log(row)
        bar.set_postfix(ret=f"{ep_return:.1f}", success=int(success))

        if (episode + 1) % cfg.checkpoint.every == 0 or episode + 1 == cfg.collector.episodes:
            save_checkpoint(
                run_dir,
                {
                    "episode": episode + 1,
                    "frames": frames,
                    "wall_s": timer(),
                    "loss": loss.state_dict(),
                    "actor_opt": actor_opt.state_dict(),
                    "critic_opt": critic_opt.state_dict(),
                    "alpha_opt": alpha_opt.state_dict(),
                    "obs_loc": obs_norm.loc.clone(),
                    "obs_scale": obs_norm.scale.clone(),
                    "rng": rng_state(),
                },
                buffer,
            )

    summary = finish_run(
        run_dir,
        cfg,
        frames,
        timer(),
        cfg.collector.init_random_episodes,
        [random_collector, policy_collector],
        [env, eval_env],
    )
    lock.release()
    return summary


if __name__ == "__main__":
    main()
