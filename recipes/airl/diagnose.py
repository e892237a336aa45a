"""How well does a run's world model predict pushes, and where episodes end? One JSON object.

    python -m recipes.airl.diagnose runs/airl/PushBall-dense/seed0
    # refit a fresh model on the run's replay buffer with other settings, then the same report
    python -m recipes.airl.diagnose RUN --refit world_model.max_steps=1500 world_model.patience=1000

Two measures, both in metres of the object's plane x (push tasks):

- ``one_step_push_ratio``: median of predicted / real object displacement over the stored
  transitions in which the object moved more than ``PUSHED_M`` (the contact transitions the
  planner's extrinsic value depends on). 1 is a model that has learnt to push.
- ``forward_push``: from ``--starts`` reset states, ``--horizon`` decisions of full forward
  action, imagined (member mean, no noise) against the real env: the object's x at the end.
  A model that predicts the object stops while the tool moves on gives the planner no reason
  to push.

With ``value.enabled`` the run's terminal value is checked as well (``terminal_value``): its
``V`` at each episode's first decision against the discounted return that followed in the
buffer, over the last ``--episodes`` episodes: their means and correlation. The return is cut
at the episode's end, which ``V`` does not see: a calibrated ``V`` differs from it by the
discounted tail (``gamma ** T`` of a value, about 12 % with gamma 0.9 over 20 decisions). A
``V`` far above the returns is one the planner will chase. ``value_range`` is the unclipped
``V`` over every stored state against the range the rewards allow (``TerminalValue.bounds``)
and the share of states outside it: a value that diverged leaves it by orders of magnitude.

``--far-starts Y [Y ...]`` (push tasks) plans one episode from each lateral start ``Y`` with
the run's planner, value and prior as they are (nothing learns), and reports its success, the
object's end position, and the terminal value with the object left there: ``V`` with the tool
just behind it as seen from the goal (where a push moves it towards the goal) against the
largest ``V`` over that place and a grid of tool positions (the workspace), and where that tool
is. A value that rates the object's place by where the tool is gives a planner a way to score
without moving the object: the tool sent to that place.

``--value-members K`` (push tasks) asks whether pessimism over an ensemble of values would stop
that: it fits ``K`` fresh values with the run's value settings, each on its own bootstrap of
the buffer (``--value-steps`` steps from scratch), and takes the last ``--episodes`` episodes
that ended with the object outside the goal. With the object left where each ended, it reports
how much the best grid place more than ``FAR_M`` from the object rates above the tool just
behind it (``far_minus_behind``: the median over those episodes, and the share above 1), for
the run's own value and for the members read as their mean, their mean less one and two stds,
and their minimum. For an object outside the goal no such place is worth more than the push
from behind; members that disagree where the data has no such object-tool pair would bring
the pessimistic readings' gap to 0 or below.

``--scripted Y [Y ...]`` (push tasks) asks whether a far start fails in the search or in the
model. From each lateral start ``Y`` the scripted pusher
(:class:`tactile_airl_envs.scripted.ScriptedPusher`, told the run's action repeat), which
solves such starts, pushes one episode in the real env. At each of its decisions that has a
horizon of its actions left, the run's planner scores those actions with its own FEEF, imagined
from the real state there, and plans afresh from that state (no warm start): its chosen plan's
score beside the scripted one's (``value``, with its ``extrinsic`` and ``info_gain`` terms),
and ``scripted_better``: the share of those decisions at which the scripted actions score
higher. The planner's own episode from the same start follows (``planner_success``). A
scripted plan the model scores above the planner's choice is one the search did not find; one
it scores below is a push the model does not credit.

``--plan-with KEY=VALUE ...`` plans the episodes of ``--far-starts`` and ``--scripted`` with
the run's planner settings changed (``planner.*`` and ``value.pessimism*``: what the planner
reads of the config, not what was learnt), so that planning levers are compared on one
learnt model from the same starts. ``far_starts_success`` counts the planned successes.

``--past-termination K`` asks whether the planner's imagination knows where an episode ends.
Over the buffer's real terminations (ScrewNut: the nut seated, with or without low shear) it
reports the reward model's reward at the terminating transition, then imagines ``K`` decisions
on past it (each member its own trajectory, repeating the action that ended it) and reports the
reward model per step and the terminal value at the real and the last imagined state, the
members' mean as the planner scores them, each averaged over the terminations that were
successes and over those that were not. The real episode earns nothing
after it ends; a reward model that credits the imagined steps beyond gives a plan that reaches
the end sooner, well or not, that much more.

``--member-returns K`` asks whether a lower bound over the members tells the episodes that
failed from those that succeeded, before a plan is chosen for it. For each of the buffer's
last ``--episodes`` episodes it takes the last ``K`` decisions before the episode's end and
scores their real actions, imagined from the real state ``K`` decisions before, with the
run's FEEF without exploration:
the members' mean return (rewards plus ``V`` at the end, weighted by where the run's
termination model says the episode ends), the bound over ``V`` alone (``value.pessimism_over:
value``) and over each member's whole return (``return``), at the run's ``value.pessimism``
(1 where it is 0). Per outcome: each score's mean, the members' std of the return, and the real
reward over those decisions; and per score, ``auc``: the chance that a succeeded episode scores
above a failed one (0.5: the score cannot tell them apart). A plan picks what scores highest,
so a score that rates the failures as the successes lets it pick them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.objectives.value.functional import reward2go

from recipes.airl.builders import (
    fit_settings,
    load_run,
    make_loss_module,
    make_planner,
    make_policy_prior,
    make_value_loss,
    make_world_model,
)
from recipes.common.envs import episode_frames, make_env, relative_position_features
from tactile_airl_envs.push import GOAL_X, GOAL_Y
from tactile_airl_envs.scripted import OBJECT_HALF_SIZE, ScriptedPusher
from torchrl_airl.envs import StateLayout
from torchrl_airl.feef import FEEF
from torchrl_airl.modules import WorldModel
from torchrl_airl.trainers import fit_terminal_value, fit_world_model

PUSHED_M = 0.02  # object displacement per decision that counts as pushed
OBJECT_PART = "object_position"  # the push tasks' part whose first index is OBJECT_X
OBJECT_X = 6  # state index of the object's plane x in the push tasks
# The push tasks' tool grid for --far-starts: the pad target's reach on the slope plane (m).
TOOL_GRID_X = (0.2, 0.7)
TOOL_GRID_Y = (-0.45, 0.45)
TOOL_BEHIND_M = 0.07  # the tool's centre behind the object's, touching it (push tasks)
FAR_M = 0.15  # a tool place this far from the object's centre is not pushing it
GOAL_XY = (sum(GOAL_X) / 2, sum(GOAL_Y) / 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--refit", nargs="*", default=None, help="world_model.* overrides")
    parser.add_argument("--starts", type=int, default=3)
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--episodes", type=int, default=30, help="for the terminal value")
    parser.add_argument(
        "--far-starts", type=float, nargs="*", default=[], help="lateral starts to plan from (m)"
    )
    parser.add_argument(
        "--scripted", type=float, nargs="*", default=[], help="lateral starts to push from (m)"
    )
    parser.add_argument(
        "--plan-with", nargs="*", default=[], help="planner.* and value.pessimism* overrides"
    )
    parser.add_argument(
        "--value-members", type=int, default=0, help="fresh values on bootstraps to compare"
    )
    parser.add_argument("--value-steps", type=int, default=3000, help="each member's fit steps")
    parser.add_argument(
        "--past-termination", type=int, default=0, help="decisions imagined past each real end"
    )
    parser.add_argument(
        "--member-returns", type=int, default=0, help="decisions before each end to score"
    )
    args = parser.parse_args()
    counts = (args.value_members, args.past_termination, args.member_returns)
    if min(counts) < 0 or args.value_steps < 1:
        parser.error(
            "--value-members, --past-termination and --member-returns must be >= 0 and "
            "--value-steps >= 1"
        )
    torch.set_num_threads(1)

    cfg, state, buffer = load_run(args.run_dir)
    if args.value_members and not cfg.value.enabled:
        parser.error("--value-members fits the run's value settings, and its value.enabled is off")
    run_cfg = cfg  # the run's own, whatever --refit changes
    plan_cfg = planning_config(cfg, args.plan_with, parser)
    loc, scale = state["obs_loc"], state["obs_scale"]
    env = make_env(cfg.env, args.seed, loc, scale)
    # The push measures read the object's plane x, which only the push tasks declare.
    push_task = OBJECT_PART in StateLayout.from_env(env.base_env._env)
    if not push_task and (args.far_starts or args.value_members or args.scripted):
        parser.error(
            f"--far-starts, --scripted and --value-members need a push task ({OBJECT_PART})"
        )

    report = {
        "run_dir": str(args.run_dir),
        "episodes": state["episode"],
        "transitions": len(buffer),
    }
    if args.refit is None:
        ensemble, reward_model = make_world_model(cfg, env)
        loss = make_loss_module(cfg, ensemble, reward_model, torch.Generator())
        loss.load_state_dict(state["loss"])
    else:
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(args.refit))
        torch.manual_seed(0)
        ensemble, reward_model = make_world_model(cfg, env)
        generator = torch.Generator().manual_seed(0)
        loss = make_loss_module(cfg, ensemble, reward_model, generator)
        info = fit_world_model(
            loss, buffer, lr=cfg.world_model.lr, generator=generator, **fit_settings(cfg)
        )
        report["refit"] = {"overrides": args.refit, "steps": info["steps"]}

    ends = loss.termination_model  # where imagined episodes end, with world_model.termination
    data = buffer[: len(buffer)]
    if push_task:
        report.update(push_measures(ensemble, env, data, loc, scale, args))
    if "value_loss" in state:  # the run's own value settings, whatever --refit changes
        report["terminal_value"] = value_calibration(run_cfg, env, state, data, args.episodes)
    if args.plan_with:
        report["plan_with"] = args.plan_with
    if args.far_starts:
        report["far_starts"] = far_starts(plan_cfg, env, state, ensemble, reward_model, args)
        report["far_starts_success"] = sum(e["success"] for e in report["far_starts"])
    if args.scripted:
        report["scripted"] = scripted_starts(
            plan_cfg, env, state, ensemble, reward_model, args, ends
        )
    if args.value_members:
        report["value_members"] = value_members(run_cfg, env, state, data, args)
    if args.past_termination:
        value = run_value(run_cfg, env, state) if "value_loss" in state else None
        report["past_termination"] = past_termination(
            ensemble, reward_model, value, data, args.past_termination, ends
        )
    if args.member_returns:
        value = run_value(run_cfg, env, state) if "value_loss" in state else None
        kappa = run_cfg.value.pessimism or 1.0
        report["member_returns"] = member_returns(
            ensemble, reward_model, value, data, args.member_returns, kappa, ends, args.episodes
        )
    env.close()
    print(json.dumps(report))


PLANNING_KEYS = ("planner.", "value.pessimism")  # what the planner reads, not what is learnt


def planning_config(cfg, overrides: list[str], parser):
    """The run's config with ``--plan-with``'s overrides: planning keys of the recipe's only."""
    bad = [o for o in overrides if "=" not in o or not o.startswith(PLANNING_KEYS)]
    if bad:
        parser.error(f"--plan-with takes planner.* and value.pessimism* KEY=VALUE, got {bad}")
    changed = OmegaConf.merge(cfg, OmegaConf.from_dotlist(overrides))
    absent = object()
    keys = [o.split("=")[0] for o in overrides]
    unknown = [k for k in keys if OmegaConf.select(cfg, k, default=absent) is absent]
    if unknown:
        parser.error(f"--plan-with: the run's config has no {unknown}")
    return changed


def push_measures(ensemble, env, data, loc, scale, args) -> dict:
    """``one_step_push_ratio`` and ``forward_push``: see the module's docstring."""
    out = {}
    obs, nxt = data["observation"], data["next", "observation"]
    real = ((nxt - obs) * scale)[:, OBJECT_X]
    pushed = real > PUSHED_M
    with torch.no_grad():
        mean, _ = ensemble.predict_next(obs[pushed], data["action"][pushed])
    predicted = ((mean.mean(0) - obs[pushed]) * scale)[:, OBJECT_X]
    out["pushed_transitions"] = int(pushed.sum())
    # null until the run has pushed the object at least once
    ratio = (predicted / real[pushed]).median().item() if pushed.any() else None
    out["one_step_push_ratio"] = ratio

    action = torch.zeros(env.action_spec.shape)
    action[0] = 1.0
    imagined_x, real_x = [], []
    for _ in range(args.starts):
        td = env.reset()
        start = td["observation"]
        states = ensemble.imagine(
            start.unsqueeze(0), action.expand(1, args.horizon, -1), sample=False
        ).states
        imagined_x.append((states[:, 0, -1] * scale + loc)[:, OBJECT_X].mean().item())
        for _ in range(args.horizon):
            td["action"] = action
            td = env.step(td)["next"]
        real_x.append((td["observation"] * scale + loc)[OBJECT_X].item())
    out["forward_push"] = {
        "horizon": args.horizon,
        "start_x": round((start * scale + loc)[OBJECT_X].item(), 3),
        "imagined_end_x": [round(x, 3) for x in imagined_x],
        "real_end_x": [round(x, 3) for x in real_x],
    }
    return out


def past_termination(ensemble, reward_model, value, data, steps: int, termination=None) -> dict:
    """``--past-termination``: see the module's docstring. With the run's ``termination``
    model, also its probability of an end at the real ends and elsewhere, and the imagined
    rewards after an end weighted by the probability that the episode still runs, as the
    planner weights them."""
    ended = data["next", "terminated"].reshape(-1).bool()
    success = data["next", "is_success"].reshape(-1).bool()[ended]
    report = {"terminations": int(ended.sum()), "successes": int(success.sum()), "steps": steps}
    if not ended.any():
        return report
    groups = {"success": success, "failure": ~success}

    def by_outcome(x: torch.Tensor) -> dict:
        return mean_by_outcome(x, groups)

    obs, action = data["observation"][ended], data["action"][ended]
    last = data["next", "observation"][ended]
    with torch.no_grad():
        report["reward_at_termination"] = by_outcome(reward_model(obs, action, last))
        # [E, terminations, steps + 1, D]: each member's own trajectory, scored as the planner
        # scores them (the members' mean of the reward, and of the value).
        states = ensemble.imagine(last, action[:, None].expand(-1, steps, -1), sample=False).states
        act = action.expand(states.shape[0], -1, -1)
        after, weighted = [], []  # per imagined step: {outcome: mean reward}
        running = torch.ones(states.shape[:2])  # [E, terminations]: after the real end
        if termination is not None:
            running = 1 - termination(obs, action, last).expand_as(running)
            p = termination(data["observation"], data["action"], data["next", "observation"])
            report["termination_probability"] = {
                "at_ends": round(p.reshape(-1)[ended].mean().item(), 3),
                "elsewhere": round(p.reshape(-1)[~ended].mean().item(), 4),
            }
        for k in range(steps):
            step = reward_model(states[:, :, k], act, states[:, :, k + 1])  # [E, terminations]
            after.append(by_outcome(step.mean(0)))
            weighted.append((step * running).mean(0))
            if termination is not None:
                running = running * (1 - termination(states[:, :, k], act, states[:, :, k + 1]))
        report["reward_after"] = {k: [a[k] for a in after] for k in groups}
        report["reward_after_sum"] = {
            k: None if v[0] is None else round(sum(v), 3) for k, v in report["reward_after"].items()
        }
        if termination is not None:
            report["reward_after_weighted_sum"] = by_outcome(torch.stack(weighted).sum(0))
        if value is not None:
            report["value_at_termination"] = by_outcome(value(last))
            report["value_after"] = by_outcome(value(states[:, :, -1]).mean(0))
    return report


def mean_by_outcome(x: torch.Tensor, groups: dict[str, torch.Tensor], digits: int = 3) -> dict:
    """``{outcome: mean of x}`` over each group's finite entries (``None`` where it has none):
    a trajectory the model diverged on is left out, and counted where the report says."""
    return {
        k: round(x[g & x.isfinite()].mean().item(), digits) if (g & x.isfinite()).any() else None
        for k, g in groups.items()
    }


def auc(high: torch.Tensor, low: torch.Tensor) -> float | None:
    """The chance that a draw of ``high`` exceeds one of ``low`` (ties half): 1 separates them."""
    if not len(high) or not len(low):
        return None
    diff = high[:, None] - low[None, :]
    return round(((diff > 0).float() + 0.5 * (diff == 0).float()).mean().item(), 3)


def member_returns(
    ensemble,
    reward_model,
    value,
    data,
    steps: int,
    kappa: float,
    termination=None,
    episodes: int | None = None,
) -> dict:
    """``--member-returns``: see the module's docstring (``episodes``: the last ones, None
    all)."""
    done = data["next", "done"].reshape(-1).bool()
    ends = [int(e) for e in done.nonzero().reshape(-1)]
    ends = ends[-episodes:] if episodes else ends
    # The windows of `steps` transitions that end an episode and lie within it.
    ends = [e for e in ends if e + 1 >= steps and not done[e + 1 - steps : e].any()]
    report = {"episodes": len(ends), "steps": steps, "kappa": kappa}
    if not ends:
        return report
    window = torch.stack([torch.arange(e + 1 - steps, e + 1) for e in ends])  # [N, K]
    success = data["next", "is_success"].reshape(-1).bool()[window[:, -1]]
    report["successes"] = int(success.sum())
    model = WorldModel(ensemble, reward_model, termination)
    start, actions = data["observation"][window[:, 0]], data["action"][window]  # [N, D], [N, K, A]
    scores = {
        "mean": FEEF(expl_scale=0.0),
        "value_bound": FEEF(expl_scale=0.0, value_pessimism=kappa),
        "return_bound": FEEF(expl_scale=0.0, value_pessimism=kappa, pessimism_over="return"),
    }
    with torch.no_grad():
        rollout = model.imagine(start, actions, sample=False)  # one rollout, three scores
        # [N] each, NaN: diverged
        out = {name: feef(rollout, terminal_value=value).extrinsic for name, feef in scores.items()}
        # The members' spread of their own whole returns, the bound's std.
        spread = out["mean"] - out["return_bound"]
    groups = {"success": success, "failure": ~success}
    real = data["next", "reward"].reshape(-1)[window].sum(-1)

    def by_outcome(x: torch.Tensor) -> dict:
        return mean_by_outcome(x, groups)

    report["real_reward"] = by_outcome(real)
    report["return_std"] = by_outcome(spread / kappa)
    report["diverged"] = int((~out["mean"].isfinite()).sum())
    for name, score in out.items():
        finite = score.isfinite()
        report[name] = {
            **by_outcome(score),
            "auc": auc(score[finite & success], score[finite & ~success]),
        }
    return report


def last_episodes(cfg, env, data, episodes: int):
    """The last ``episodes`` whole episodes of ``data`` as ``[episodes, T]`` and the first's
    index."""
    steps = episode_frames(env, cfg.env.action_repeat)
    n = data.shape[0] // steps
    first = max(0, n - episodes)
    return data[first * steps : n * steps].reshape(n - first, steps), first


def start_returns(rows, discount: float) -> torch.Tensor:
    """The discounted return from each episode's first decision: ``[episodes, T] -> [episodes]``."""
    return reward2go(rows["next", "reward"], rows["next", "done"], discount)[:, 0, 0]


def correlation(a: torch.Tensor, b: torch.Tensor) -> float | None:
    pair = torch.stack([a, b])
    return round(torch.corrcoef(pair)[0, 1].item(), 3) if pair.std(1).min() > 0 else None


def run_value(cfg, env, state):
    """The run's terminal value as its checkpoint holds it."""
    value_loss, _ = make_value_loss(cfg, env)
    value_loss.load_state_dict(state["value_loss"])
    return value_loss.value


def value_calibration(cfg, env, state, data, episodes: int) -> dict:
    value = run_value(cfg, env, state)
    rows, first = last_episodes(cfg, env, data, episodes)
    n = first + rows.shape[0]
    returns = start_returns(rows, value.discount)
    with torch.no_grad():
        v = value(rows["observation"][:, 0])
    corr = correlation(v, returns)
    with torch.no_grad():
        every = value.unbounded(data["observation"])
    low, high = (b.item() for b in value.bounds())
    return {
        "episodes": [first, n - 1],
        "value_mean": round(v.mean().item(), 3),
        "return_mean": round(returns.mean().item(), 3),
        "correlation": corr,
        "value_range": {
            "bounds": [round(low, 3), round(high, 3)],
            "unclipped": [round(every.min().item(), 3), round(every.max().item(), 3)],
            "outside": round(((every < low) | (every > high)).float().mean().item(), 4),
        },
    }


def run_planner(cfg, env, state, ensemble, reward_model, seed: int, ends=None):
    """The run's planner with its value, prior and termination model as the checkpoint holds
    them (nothing learns), and the value (``None`` without one)."""
    value = run_value(cfg, env, state) if "value_loss" in state else None
    prior_loss = make_policy_prior(cfg, env)
    if prior_loss is not None and "prior_loss" in state:
        prior_loss.load_state_dict(state["prior_loss"])
    prior = prior_loss.policy if prior_loss is not None else None
    return make_planner(cfg, env, ensemble, reward_model, seed, value, prior, ends), value


def far_starts(cfg, env, state, ensemble, reward_model, args) -> list[dict]:
    """One planned episode per start of ``args.far_starts``; see the module's docstring."""
    planner, value = run_planner(cfg, env, state, ensemble, reward_model, args.seed)
    loc, scale = state["obs_loc"], state["obs_scale"]
    steps = episode_frames(env, cfg.env.action_repeat)
    out = []
    for y in args.far_starts:
        rollout = planned_episode(planner, env, y, steps)
        last = rollout["next", "observation"][-1]
        episode = {
            "start_y": y,
            "success": bool(rollout["next", "is_success"][-1].all()),
            "object_end": [round(v, 3) for v in (last * scale + loc)[6:8].tolist()],
        }
        if value is not None:
            episode["value_object_left_there"] = value_by_tool(value, last, env, loc, scale)
        out.append(episode)
    return out


def planned_episode(planner, env, start_y: float, steps: int):
    """One episode from the lateral start ``start_y``, planned as the run plans (nothing
    learns)."""
    planner.reset()
    start = env.reset(options={"start_y": start_y})
    with torch.no_grad():
        return env.rollout(steps, planner, auto_reset=False, tensordict=start)


def scripted_episode(cfg, env, loc, scale, start_y: float, steps: int):
    """The scripted pusher's episode from ``start_y``: its decisions' observations ``[T, D]``
    and actions ``[T, A]``, and whether it succeeded."""
    pusher = ScriptedPusher(OBJECT_HALF_SIZE[cfg.env.id], steps_per_action=cfg.env.action_repeat)
    td = env.reset(options={"start_y": start_y})
    observations, actions = [], []
    for _ in range(steps):
        observations.append(td["observation"])
        # The pusher reads plane positions of the unnormalised state, the observation's head.
        raw = (td["observation"] * scale + loc).double().numpy()
        actions.append(torch.as_tensor(pusher({"state": raw})))
        td["action"] = actions[-1]
        td = env.step(td)["next"]
        if td["done"].any():
            break
    return torch.stack(observations), torch.stack(actions), bool(td["is_success"].all())


def scripted_starts(cfg, env, state, ensemble, reward_model, args, ends=None) -> list[dict]:
    """``--scripted``: see the module's docstring."""
    planner, _ = run_planner(cfg, env, state, ensemble, reward_model, args.seed, ends)
    loc, scale = state["obs_loc"], state["obs_scale"]
    steps = episode_frames(env, cfg.env.action_repeat)
    horizon = planner.planning_horizon
    out = []
    for y in args.scripted:
        obs, actions, success = scripted_episode(cfg, env, loc, scale, y, steps)
        decisions = list(range(len(actions) - horizon + 1))
        windows = torch.stack([actions[t : t + horizon] for t in decisions])  # [P, H, A]
        chosen = []
        # The decisions taken, which a time-limited planner reads (step_count): the scripted
        # actions are scored with the episode's end where the planner's choice is.
        taken = TensorDict({"step_count": torch.tensor(decisions)[:, None]}, [len(decisions)])
        left = planner.decisions_left(taken, len(decisions))
        with torch.no_grad():
            scripted = planner.score(obs[decisions], windows, left)
            for t in decisions:
                planner.reset()
                at = {"observation": obs[t], "step_count": taken["step_count"][t]}
                chosen.append(planner(TensorDict(at, [])))
        chosen = torch.stack(chosen)
        rollout = planned_episode(planner, env, y, steps)

        def terms(value, extrinsic, info_gain) -> dict:
            return {
                "value": [round(v, 3) for v in value.reshape(-1).tolist()],
                "extrinsic": [round(v, 3) for v in extrinsic.reshape(-1).tolist()],
                "info_gain": [round(v, 3) for v in info_gain.reshape(-1).tolist()],
            }

        planned = chosen["feef_value"].reshape(-1)
        out.append(
            {
                "start_y": y,
                "scripted_success": success,
                "planner_success": bool(rollout["next", "is_success"][-1].all()),
                "decisions": decisions,
                "scripted": terms(scripted.value, scripted.extrinsic, scripted.info_gain),
                "planner": terms(planned, chosen["feef_extrinsic"], chosen["feef_info_gain"]),
                "scripted_better": round((scripted.value > planned).float().mean().item(), 3),
            }
        )
    return out


def tool_grid(obs, env, loc, scale, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The tool's places ``[1 + n * n, 2]`` and ``obs`` with the tool moved to each
    ``[1 + n * n, D]``, the object-minus-tool features following it. The first place is just
    behind the object as seen from the goal, where a push moves it towards the goal (up the
    slope for an object at the goal's centre); the others are the workspace grid."""
    x = obs * scale + loc  # unnormalised: [state, touch, object_minus_tool]
    gx, gy = torch.meshgrid(
        torch.linspace(*TOOL_GRID_X, n), torch.linspace(*TOOL_GRID_Y, n), indexing="ij"
    )
    tools = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
    target = x[[OBJECT_X, OBJECT_X + 1]]
    away = target - torch.tensor(GOAL_XY)
    away = away / away.norm() if away.norm() > 1e-6 else torch.tensor([-1.0, 0.0])
    tools = torch.cat([(target + TOOL_BEHIND_M * away)[None], tools])
    grid = x.expand(len(tools), -1).clone()
    grid[:, 0:2] = tools
    grid = (grid - loc) / scale
    derived = relative_position_features(env)  # the offsets follow the moved tool
    if derived is not None:
        grid[:, list(derived.index)] = grid @ derived.weight.T + derived.bias
    return tools, grid


def value_by_tool(value, obs, env, loc, scale, n: int = 19) -> dict:
    """``V`` with the object where ``obs`` has it and the tool moved over the workspace grid:
    tool just behind the object (seen from the goal), and the best of that place and the
    grid's."""
    tools, grid = tool_grid(obs, env, loc, scale, n)
    with torch.no_grad():
        v = value(grid)
    best = int(v.argmax())
    return {
        "tool_behind": round(v[0].item(), 2),
        "best_over_tool_grid": round(v[best].item(), 2),
        "best_tool": [round(t, 3) for t in tools[best].tolist()],
        "bounds": [round(b.item(), 2) for b in value.bounds()],
    }


def value_members(cfg, env, state, data, args, n: int = 13) -> dict:
    """``--value-members``: see the module's docstring."""
    own = run_value(cfg, env, state)
    members = []
    for k in range(args.value_members):
        torch.manual_seed(args.seed + k)
        loss, updater = make_value_loss(cfg, env)
        optimizer = torch.optim.Adam(loss.value.parameters(), lr=cfg.value.lr)
        generator = torch.Generator().manual_seed(args.seed + k)
        rows = torch.randint(data.shape[0], (data.shape[0],), generator=generator)
        fit_terminal_value(
            loss,
            data[rows],
            optimizer=optimizer,
            target_updater=updater,
            steps=args.value_steps,
            batch_size=cfg.value.batch_size,
            generator=generator,
        )
        members.append(loss.value)
    rows, first = last_episodes(cfg, env, data, args.episodes)
    ends = rows[:, -1]
    failed = ~ends["next", "is_success"].reshape(-1).bool()
    # Whether the values still tell good starts from bad: their V at each episode's first
    # decision against the return that followed.
    returns = start_returns(rows, own.discount)
    with torch.no_grad():
        starts = torch.stack([m(rows["observation"][:, 0]) for m in members])
        run_starts = own(rows["observation"][:, 0])
    report = {
        "members": args.value_members,
        "steps": args.value_steps,
        "episodes": [first, first + rows.shape[0] - 1],
        "failed": int(failed.sum()),
        "bounds": [round(b.item(), 2) for b in own.bounds()],
        "start_correlation": {
            "run": correlation(run_starts, returns),
            "mean": correlation(starts.mean(0), returns),
        },
    }
    if not failed.any():
        return report
    loc, scale = state["obs_loc"], state["obs_scale"]
    last = ends["next", "observation"][failed]
    # [failed episodes, 1 + n * n, D]: the tool behind the object first, then the grid, which
    # is the same for every episode.
    places = [tool_grid(obs, env, loc, scale, n) for obs in last]
    grids = torch.stack([grid for _, grid in places])
    workspace = places[0][0][1:]  # [n * n, 2]
    objects = (last * scale + loc)[:, [OBJECT_X, OBJECT_X + 1]]
    # [failed, n * n]: the grid's places that do not touch the object.
    far = (workspace - objects[:, None]).norm(dim=-1) > FAR_M
    with torch.no_grad():
        v = torch.stack([m(grids) for m in members])  # [K, failed, 1 + n * n]
        readings = {"run": own(grids), "mean": v.mean(0), "min": v.min(0).values}
    spread = v.std(0) if len(members) > 1 else torch.zeros_like(v[0])
    readings["mean_less_1std"] = v.mean(0) - spread
    readings["mean_less_2std"] = v.mean(0) - 2 * spread

    def gap(value: torch.Tensor) -> dict:
        gaps = value[:, 1:].masked_fill(~far, -torch.inf).max(1).values - value[:, 0]
        return {
            "far_minus_behind_median": round(gaps.median().item(), 2),
            "far_better_share": round((gaps > 1.0).float().mean().item(), 2),
            "behind_mean": round(value[:, 0].mean().item(), 2),
        }

    return report | {name: gap(value) for name, value in readings.items()}


if __name__ == "__main__":
    main()
