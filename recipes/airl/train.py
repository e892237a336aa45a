"""Tactile-AIRL: fit an ensemble world model between episodes, act with the FEEF planner.

Run from the repository root:

    python -m recipes.airl.train                                   # PushBall, dense reward
    python -m recipes.airl.train env.kwargs.reward_type=sparse seed=2
    python -m recipes.airl.train planner.expl_scale=0 tag=-noig    # ablation: no information gain
    python -m recipes.airl.train resume=true ...                   # continue a killed run

Reads top to bottom: env, world model and its loss, planner, buffer, then one episode per
iteration: (fit the world model, plan) or act at random, store, log, evaluate, checkpoint.
"""

from __future__ import annotations

import copy

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.modules import RandomPolicy

from recipes.airl.builders import (
    BackgroundFit,
    episode_fit_settings,
    make_loss_module,
    make_planner,
    make_policy_prior,
    make_reflection,
    make_replay_buffer,
    make_value_loss,
    make_world_model,
    moved_sample_weights,
    success_weights,
)
from recipes.common.checks import COMMON_RULES, check_config, is_int, warn_if_all_random
from recipes.common.envs import (
    check_goal_frame,
    episode_frames,
    make_collector,
    make_env,
    resolve_config_parts,
)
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
from torchrl_airl.feef import INFO_GAIN_AFTER_END, PESSIMISM_OVER
from torchrl_airl.trainers import fit_policy_prior, fit_terminal_value, fit_world_model

# What the terminal value reads (builders.make_value_loss).
VALUE_FEATURES = ("dims", "goal_frame")
# Observation-feature lists that may name the task's parts (recipes.common.envs.resolve_parts),
# each null for every feature.
PART_KEYS = (
    "world_model.input_dims",
    "world_model.reward_input_dims",
    "planner.info_gain_dims",
    "value.input_dims",
)
# Read only while oversampling is on (ScrewNut has no object_position to name).
MOVED_KEY = "world_model.oversample_moved.dims"


def part_keys(cfg: DictConfig) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``resolve_parts``' keys for this config: :data:`PART_KEYS`, and the moved-object dims
    (kept as a list) while oversampling reads them."""
    moved = cfg.world_model.oversample_moved.fraction > 0
    return PART_KEYS, (MOVED_KEY,) if moved else ()


RULES = {
    **COMMON_RULES,
    "collector.seed_episodes": (is_int(1), "an integer >= 1 (the first fit needs data)"),
    "world_model.holdout_fraction": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "value.pessimism": (lambda v: 0 <= v < float("inf"), "a finite number >= 0"),
    "value.reset_each_episode": (lambda v: isinstance(v, bool), "true or false"),
    "planner.time_limit": (lambda v: isinstance(v, bool), "true or false"),
    "planner.info_gain_after_end": (
        lambda v: v in INFO_GAIN_AFTER_END,
        f"one of {', '.join(INFO_GAIN_AFTER_END)}",
    ),
    "value.pessimism_over": (
        lambda v: v in PESSIMISM_OVER,
        f"one of {', '.join(PESSIMISM_OVER)}",
    ),
    "value.features": (lambda v: v in VALUE_FEATURES, f"one of {', '.join(VALUE_FEATURES)}"),
    "prior.num_samples": (is_int(1), "an integer >= 1, below planner.num_candidates - 1"),
}


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_dir = run_folder(cfg)
    with refusals_leave_no_folder(run_dir):
        check_config(cfg, RULES)
        resolve_config_parts(cfg, *part_keys(cfg))
        if cfg.value.enabled and cfg.value.features == "goal_frame":
            check_goal_frame(cfg.env)
        buffer = make_replay_buffer(cfg)
        lock, state = open_run(cfg, run_dir, buffer)
    warn_if_all_random(cfg, "collector.seed_episodes", "planner")
    torch.set_num_threads(cfg.threads)
    resume = state is not None
    set_seed(cfg.seed)

    # Env: the same builder as the SAC recipe; its normalisation is saved with the run.
    norm = (state["obs_loc"], state["obs_scale"]) if resume else (None, None)
    env = make_env(cfg.env, cfg.seed, *norm)
    obs_norm = env.transform[-1]
    frames_per_episode = episode_frames(env, cfg.env.action_repeat)

    # World model, its loss and the planner that imagines with it.
    ensemble, reward_model = make_world_model(cfg, env)
    fit_generator = torch.Generator().manual_seed(cfg.seed)
    loss = make_loss_module(cfg, ensemble, reward_model, fit_generator)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.world_model.lr)
    # Optional terminal value V(o_H): the extrinsic value beyond the horizon.
    value_loss, value_updater = make_value_loss(cfg, env) or (None, None)
    terminal_value = value_loss.value if value_loss is not None else None
    value_optimizer = (
        torch.optim.Adam(terminal_value.parameters(), lr=cfg.value.lr) if value_loss else None
    )
    # Optional policy prior: cloned from the successful episodes, proposes CEM candidates.
    prior_loss = make_policy_prior(cfg, env)
    policy_prior = prior_loss.policy if prior_loss is not None else None
    prior_optimizer = (
        torch.optim.Adam(prior_loss.parameters(), lr=cfg.prior.lr) if prior_loss else None
    )
    # With world_model.fit_while_acting the planner acts on copies while the next fit runs.
    overlap = cfg.world_model.fit_while_acting
    live = (ensemble, reward_model, terminal_value, policy_prior, loss.termination_model)
    plan_ensemble, plan_reward, plan_value, plan_prior, plan_ends = (
        (copy.deepcopy(m) for m in live) if overlap else live
    )
    planner = make_planner(
        cfg, env, plan_ensemble, plan_reward, cfg.seed, plan_value, plan_prior, plan_ends
    )
    start_episode, frames, wall = 0, 0, 0.0
    if resume:
        loss.load_state_dict(state["loss"])
        optimizer.load_state_dict(state["optimizer"])
        if value_loss is not None:
            value_loss.load_state_dict(state["value_loss"])
            value_optimizer.load_state_dict(state["value_optimizer"])
        if prior_loss is not None:
            prior_loss.load_state_dict(state["prior_loss"])
            prior_optimizer.load_state_dict(state["prior_optimizer"])
        start_episode, frames, wall = state["episode"], state["frames"], state["wall_s"]

    reflection = make_reflection(cfg, env)

    def fit(data, episode: int) -> dict:
        """The world model, then the terminal value, on ``data``: the between-episode fit."""
        info = fit_world_model(
            loss,
            data,
            optimizer=optimizer,
            generator=fit_generator,
            sample_weights=moved_sample_weights(cfg, data, obs_norm.scale),
            augment=reflection,
            **episode_fit_settings(cfg, episode - cfg.collector.seed_episodes),
        )
        if value_loss is not None:
            info["value"] = fit_terminal_value(
                value_loss,
                data,
                optimizer=value_optimizer,
                target_updater=value_updater,
                steps=cfg.value.steps,
                batch_size=cfg.value.batch_size,
                reinit=cfg.value.reset_each_episode,
                generator=fit_generator,
            )
        weights = success_weights(data[:], frames_per_episode) if prior_loss else None
        if weights is not None:  # nothing to clone before the first success
            info["prior"] = fit_policy_prior(
                prior_loss,
                data,
                optimizer=prior_optimizer,
                steps=cfg.prior.steps,
                batch_size=cfg.prior.batch_size,
                weights=weights,
                generator=fit_generator,
            )
        return info

    pairs = [(ensemble, plan_ensemble), (reward_model, plan_reward)]
    if value_loss is not None:
        pairs.append((terminal_value, plan_value))
    if prior_loss is not None:
        pairs.append((policy_prior, plan_prior))
    if loss.termination_model is not None:
        pairs.append((loss.termination_model, plan_ends))
    background = BackgroundFit(fit, pairs)
    background.copy_weights()  # a resumed run's planner acts on the checkpointed fit
    if resume:  # the checkpointed fit's losses, not logged yet when the run was killed
        background.pending_info = state["background_info"]
    fields = ["frames", "return", "success", "wall_s", "eval/return", "eval/success"]
    fields += ["charts/extrinsic", "charts/info_gain", "charts/diverged", "losses/val_nll"]
    fields += ["losses/val_reward_mse"]
    fields += ["losses/value", "charts/value", "time/fit_s", "time/act_s"]
    if prior_loss is not None:  # the cloned actions' mean error, in half action ranges
        fields += ["losses/prior_action_error"]
    if loss.termination_model is not None:
        fields += ["losses/val_termination_bce"]
    log = EpisodeLog(run_dir, cfg, fields, resume_episode=start_episode if resume else None)
    OmegaConf.save(cfg, run_dir / "config.yaml")
    record_start(run_dir, resume)

    random_collector = make_collector(env, RandomPolicy(env.action_spec), frames_per_episode)
    planner_collector = make_collector(env, planner, frames_per_episode)
    if resume:
        # Restored after the collectors exist: building one runs its policy once on a fake
        # tensordict, which draws from the planner's generator and torch's global one.
        fit_generator.set_state(state["fit_generator"])
        planner.generator.set_state(state["planner_generator"])
        set_rng_state(state["rng"])
    eval_env = None
    timer = Timer(offset=wall)
    bar = episode_bar(cfg, start_episode, "AIRL")
    for episode in bar:
        row = {"episode": episode}
        env.set_seed(episode_seed(cfg, episode))
        if episode < cfg.collector.seed_episodes:
            data = next(iter(random_collector))
        else:
            # Fit between episodes on everything collected so far (the paper's training loop).
            t0 = timer()
            if not overlap:
                info = fit(buffer, episode)
            else:
                # Wait for the fit started an episode ago (its weights go to the planner),
                # start the next one on a snapshot, and act while it runs. The first planned
                # episode has no earlier fit to act on: it fits first.
                info = background.wait()
                if episode == cfg.collector.seed_episodes:
                    info = fit(buffer, episode)
                    background.copy_weights()
                else:
                    background.start(buffer[:].clone(), episode)
            t1 = timer()
            planner.reset()
            with torch.no_grad():
                data = next(iter(planner_collector))
            row["time/fit_s"] = round(t1 - t0, 2)
            row["time/act_s"] = round(timer() - t1, 2)
            row["charts/extrinsic"] = round(data["feef_extrinsic"].mean().item(), 4)
            row["charts/info_gain"] = round(data["feef_info_gain"].mean().item(), 4)
            # Candidates the model diverged on or imagined beyond its data (never chosen).
            row["charts/diverged"] = round(data["feef_diverged"].mean().item(), 4)
            if info is not None:  # None: a background fit that is still running
                if len(info["val_nll"]):
                    row["losses/val_nll"] = round(info["val_nll"].mean().item(), 4)
                if info["val_reward_mse"] is not None:
                    row["losses/val_reward_mse"] = round(float(info["val_reward_mse"]), 5)
                if info.get("val_termination_bce") is not None:
                    row["losses/val_termination_bce"] = round(info["val_termination_bce"], 5)
                if "value" in info:
                    row["losses/value"] = round(info["value"]["loss_value"], 5)
                    row["charts/value"] = round(info["value"]["value_mean"], 4)
                if "prior" in info:
                    row["losses/prior_action_error"] = round(info["prior"]["action_error"], 4)
        buffer.extend(data.reshape(-1))
        frames += data.numel()
        ep_return, success = episode_outcome(data)
        row.update(frames=frames, wall_s=round(timer(), 2))
        row.update({"return": round(ep_return, 4), "success": int(success)})

        # Evaluation: the planner as it acts, with a video of the third-person view.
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
            row["eval/return"], row["eval/success"] = evaluate(
                eval_env,
                planner,
                cfg.eval.episodes,
                frames_per_episode,
                video,
                planner.reset,
                seed=eval_seed(cfg, episode),
                generators=(planner.generator,),
            )
        log.log(row)
        bar.set_postfix(ret=f"{ep_return:.1f}", success=int(success))

        if (episode + 1) % cfg.checkpoint.every == 0 or episode + 1 == cfg.collector.episodes:
            # A running fit finishes first: the checkpoint holds its result, which a resumed
            # run's planner then starts from, as this one's next episode does.
            background.join()
            save_checkpoint(
                run_dir,
                {
                    "episode": episode + 1,
                    "frames": frames,
                    "wall_s": timer(),
                    "loss": loss.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    **(
                        {
                            "value_loss": value_loss.state_dict(),
                            "value_optimizer": value_optimizer.state_dict(),
                        }
                        if value_loss is not None
                        else {}
                    ),
                    **(
                        {
                            "prior_loss": prior_loss.state_dict(),
                            "prior_optimizer": prior_optimizer.state_dict(),
                        }
                        if prior_loss is not None
                        else {}
                    ),
                    "fit_generator": fit_generator.get_state(),
                    "planner_generator": planner.generator.get_state(),
                    "background_info": background.pending_info,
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
        cfg.collector.seed_episodes,
        [random_collector, planner_collector],
        [env, eval_env],
    )
    lock.release()
    return summary


if __name__ == "__main__":
    main()
