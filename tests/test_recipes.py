"""The recipes run end to end with a tiny budget, and a killed run resumes without losing data."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

ROOT = Path(__file__).resolve().parents[1]
BUFFER_SIZE = 1000
TINY_AIRL = [
    "collector.seed_episodes=2",
    "world_model.hidden_size=32",
    "world_model.reward_hidden_size=32",
    "world_model.max_steps=20",
    "planner.planning_horizon=3",
    "planner.num_candidates=16",
    "planner.optim_steps=2",
    "planner.top_k=4",
    "checkpoint.every=1",
    "logger.plot=false",
    f"replay_buffer.size={BUFFER_SIZE}",
    # The terminal value and the policy prior (on by default), as small as the rest.
    "value.hidden_size=16",
    "value.steps=5",
    "prior.hidden_size=16",
    "prior.steps=5",
    "prior.num_samples=4",
]
TINY_SAC = [
    "collector.init_random_episodes=1",
    "network.hidden_sizes=[32,32]",
    "optim.utd_ratio=0.25",
    "replay_buffer.batch_size=32",
    "checkpoint.every=1",
    "logger.plot=false",
]


def module(name: str, *args: str) -> list[str]:
    """``python -m recipes.<name> args``; PYTHONPATH names the repository root (see ``ENV``)."""
    return [sys.executable, "-m", f"recipes.{name}", *args]


# Subprocesses start in a temporary folder, so that nothing they write lands in the repository.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def run(method: str, run_dir: Path, *overrides: str, wait: bool = True):
    cmd = module(f"{method}.train", f"logger.run_dir={run_dir}")
    env = ENV
    proc = subprocess.Popen(
        [*cmd, *overrides],
        cwd=run_dir.parent,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    if wait:
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, out[-3000:]
    return proc


def episodes(run_dir: Path) -> list[dict]:
    with (run_dir / "episodes.csv").open() as f:
        return list(csv.DictReader(f))


def stored_transitions(run_dir: Path):
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(BUFFER_SIZE))
    buffer.loads(run_dir / state["buffer_dir"])
    return buffer[:]


def test_sac_recipe_runs_and_logs_every_episode(tmp_path):
    run_dir = tmp_path / "sac"
    run("sac", run_dir, "collector.episodes=3", "eval.every=3", *TINY_SAC)
    rows = episodes(run_dir)
    assert [int(r["episode"]) for r in rows] == [0, 1, 2]
    assert rows[-1]["eval/return"] != "" and rows[-1]["losses/qvalue"] != ""
    assert (run_dir / "videos" / "eval_00003.mp4").stat().st_size > 1000
    assert (run_dir / "summary.json").exists()


def logged(run_dir: Path) -> list[dict]:
    """The episodes' rows without their timings, which no two runs share."""
    timing = ("wall_s", "time/")
    return [{k: v for k, v in row.items() if not k.startswith(timing)} for row in episodes(run_dir)]


def failed_run(method: str, run_dir: Path, *overrides: str) -> str:
    proc = run(method, run_dir, *overrides, wait=False)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode != 0, out[-3000:]
    return out


def test_a_resumed_sac_run_continues_as_an_uninterrupted_one(tmp_path):
    # Evaluations too: each one meets the same start states in both runs.
    tiny = [*TINY_SAC, "eval.every=1", "eval.video=false"]
    run("sac", tmp_path / "resumed", "collector.episodes=2", *tiny)
    run("sac", tmp_path / "resumed", "collector.episodes=3", "resume=true", *tiny)
    run("sac", tmp_path / "uninterrupted", "collector.episodes=3", *tiny)
    assert logged(tmp_path / "resumed") == logged(tmp_path / "uninterrupted")
    # The summary names the code each part started from (one start and one resume here).
    starts = (tmp_path / "resumed" / "commits.txt").read_text().split()
    summary = json.loads((tmp_path / "resumed" / "summary.json").read_text())
    assert len(starts) == 2 and summary["commit"] == "+".join(dict.fromkeys(starts))
    # And the machine of each: this one twice, named once.
    from recipes.common.run import machine

    machines = (tmp_path / "resumed" / "machines.txt").read_text().splitlines()
    assert machines == [machine(), machine()] and summary["machine"] == machine()


def test_airl_recipe_learns_where_episodes_end_with_world_model_termination(tmp_path):
    run_dir = tmp_path / "screw"
    ends = ["env.name=ScrewNut", "env.kwargs.reward_type=sparse", "world_model.termination=true"]
    run("airl", run_dir, "collector.episodes=3", *TINY_AIRL, *ends)
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert any(k.startswith("termination_model.") for k in state["loss"])
    assert episodes(run_dir)[2]["charts/extrinsic"] != ""  # planned with it
    # The termination model's held-out loss is logged after each fit, a cross-entropy (>= 0).
    assert float(episodes(run_dir)[2]["losses/val_termination_bce"]) >= 0


def test_airl_recipe_plans_after_the_seed_episodes(tmp_path):
    run_dir = tmp_path / "airl"
    value = ["value.enabled=true", "value.hidden_size=16", "value.steps=5", "value.pessimism=1"]
    prior = ["prior.enabled=true", "prior.hidden_size=16", "prior.num_samples=4"]
    # The default eval.every evaluates once, at the end, with a video.
    run("airl", run_dir, "collector.episodes=3", *TINY_AIRL, *value, *prior)
    rows = episodes(run_dir)
    # The prior's proposals planned; with no success to clone it was never fitted.
    assert "losses/prior_action_error" in rows[0] and rows[-1]["losses/prior_action_error"] == ""
    assert "prior_loss" in torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert [int(r["episode"]) for r in rows] == [0, 1, 2]
    assert rows[-1]["eval/return"] != ""
    assert (run_dir / "videos" / "eval_00003.mp4").stat().st_size > 1000
    # Seed episodes act at random; the planner's FEEF terms are logged from then on.
    assert rows[1]["charts/info_gain"] == "" and rows[2]["charts/info_gain"] != ""
    assert float(rows[2]["losses/val_nll"]) == pytest.approx(float(rows[2]["losses/val_nll"]))

    # The diagnosis of its world model reads the same folder.
    out = subprocess.run(
        module("airl.diagnose", str(run_dir))
        + ["--far-starts", "0.35", "--value-members", "2", "--value-steps", "3"]
        + ["--scripted", "-0.4"],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    report = json.loads(out.strip().splitlines()[-1])
    assert report["episodes"] == 3 and report["transitions"] == int(rows[-1]["frames"])
    assert len(report["forward_push"]["real_end_x"]) == 3
    assert report["forward_push"]["real_end_x"][0] > report["forward_push"]["start_x"]
    # The terminal value against the returns that followed, dense reward: both negative.
    assert report["terminal_value"]["episodes"] == [0, 2]
    assert report["terminal_value"]["return_mean"] < 0
    span = report["terminal_value"]["value_range"]
    # dense reward, 3 episodes: rewards below 0 seen, maybe none above
    assert span["bounds"][0] < 0 <= span["bounds"][1] and 0 <= span["outside"] <= 1
    # A planned far start, and the value with the object left there: the grid's best is at
    # least the tool-behind value, and both lie in the value's bounds.
    [far] = report["far_starts"]
    assert far["start_y"] == 0.35 and len(far["object_end"]) == 2
    v = far["value_object_left_there"]
    low, high = v["bounds"]
    assert low <= v["tool_behind"] <= v["best_over_tool_grid"] <= high
    # The scripted pusher from a far start, which it solves, scored by the planner at each of
    # its decisions with a horizon of actions left (20 decisions, horizon 3) beside the plan
    # the planner chooses there: each score is the FEEF's sum of its two terms (expl_scale 1),
    # the information gain within [0, H log E].
    [scripted] = report["scripted"]
    assert scripted["start_y"] == -0.4 and scripted["scripted_success"] is True
    assert scripted["decisions"] == list(range(18))
    for plan in (scripted["scripted"], scripted["planner"]):
        assert all(len(plan[k]) == 18 for k in ("value", "extrinsic", "info_gain"))
        for v, ex, ig in zip(plan["value"], plan["extrinsic"], plan["info_gain"], strict=True):
            assert v == pytest.approx(ex + ig, abs=2e-3)
            assert 0 <= ig <= 3 * math.log(5) + 1e-3
    assert 0 <= scripted["scripted_better"] <= 1
    assert isinstance(scripted["planner_success"], bool)
    # Two fresh values on bootstraps, over the episodes that ended outside the goal (all three
    # of a tiny run): each reading's gap of the best far place over the tool behind is within
    # the span of the bounds (a mean less 2 stds within twice that).
    members = report["value_members"]
    assert members["members"] == 2 and members["episodes"] == [0, 2] and members["failed"] == 3
    for reading in ("run", "mean", "min", "mean_less_1std", "mean_less_2std"):
        gap = members[reading]
        assert abs(gap["far_minus_behind_median"]) <= 5 * (high - low)
        assert 0 <= gap["far_better_share"] <= 1
    assert all(c is None or -1 <= c <= 1 for c in members["start_correlation"].values())
    # Members clipped to the bounds: their mean and minimum are too (the std readings need not).
    assert all(low <= members[r]["behind_mean"] <= high for r in ("run", "mean", "min"))

    # Replayed in order: the model fitted on episodes 0-1 is scored on episode 2, unseen.
    out = subprocess.run(
        module("airl.prequential", str(run_dir))
        + ["--set", "world_model.refit_every=1", "world_model.refit_steps=5"]
        + ["world_model.reflect.probability=0.5"],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    lines = [line for line in out.splitlines() if line.startswith("{")]  # torchrl logs to stdout
    *scored, summary = (json.loads(line) for line in lines)
    assert [r["episode"] for r in scored] == [2]
    assert scored[0]["open_loop_m"] >= 0 and scored[0]["forward_push_x"] > 0
    assert summary["windows"][0]["episodes"] == [2, 2]
    assert abs(scored[0]["start_y"]) <= 0.4
    assert sum(b["episodes"] for b in summary["open_loop_m_by_start"]) == 1

    # Success by start position: the starts read back in metres, where tool and object share
    # one lateral y0 ~ U(-0.4, 0.4) (state indices 1 and 7).
    from recipes.airl.starts import MOVED_M, read_episodes, start_positions

    first, success = start_positions(run_dir)
    assert first.shape == (3, 15) and success.tolist() == [int(r["success"]) for r in rows]
    # How far each episode's object got: metres on the slope, at least what it shows at the end.
    _, _, farthest = read_episodes(run_dir)
    assert farthest.shape == (3,) and bool(((farthest >= 0) & (farthest < 1.0)).all())
    torch.testing.assert_close(first[:, 1], first[:, 7], atol=1e-4, rtol=0)
    assert first[:, 7].abs().max() <= 0.4 and first[:, 7].std() > 0.01
    out = subprocess.run(
        module("airl.starts", str(run_dir))
        + ["--after", "0", "--edges", "0", "0.2", "0.41", "--plot", str(tmp_path / "starts.png")]
        + ["--ends"],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    report = json.loads([line for line in out.splitlines() if line.startswith('{"after"')][0])
    assert [b["abs_y0"] for b in report["pooled"]] == [[0, 0.2], [0.2, 0.41]]
    assert sum(b["episodes"] for b in report["pooled"]) == 3
    moved = sum((b["moved"] or 0) * b["episodes"] for b in report["pooled"])
    assert moved == pytest.approx(float((farthest >= MOVED_M).sum()))
    assert (tmp_path / "starts.png").stat().st_size > 1000
    # How the far starts (the last bin) ended: at rest in the goal region exactly when they
    # succeeded, and where the run's model imagines their actions take the object.
    ends = report["ends"][str(run_dir)]
    assert ends["episodes"] == int((first[:, 7].abs() >= 0.2).sum())
    for e in ends["per_episode"]:
        assert abs(e["y0"]) >= 0.2 and e["imagined_error_m"] >= 0
        assert (e["to_goal_region_m"] == 0) == bool(e["success"])
    assert ends["failures"] == sum(1 - e["success"] for e in ends["per_episode"])


@pytest.mark.parametrize("fit_while_acting", [False, True])
def test_a_run_killed_mid_episode_resumes_without_losing_stored_transitions(
    tmp_path, fit_while_acting
):
    run_dir = tmp_path / "airl"
    total = 5
    # With the optional terminal value, whose weights and optimiser are checkpointed too, and
    # with and without a fit running in the background when the run is killed (then with the
    # value refitted from scratch after each episode).
    tiny = [*TINY_AIRL, "value.enabled=true", "value.hidden_size=16", "value.steps=5"]
    tiny.append(f"world_model.fit_while_acting={str(fit_while_acting).lower()}")
    tiny.append(f"value.reset_each_episode={str(fit_while_acting).lower()}")
    proc = run("airl", run_dir, f"collector.episodes={total}", *tiny, wait=False)
    deadline = time.monotonic() + 240
    # Kill once episode 3 has been checkpointed, while a later episode is being collected.
    while time.monotonic() < deadline:
        if (run_dir / "checkpoint.pt").exists() and len(episodes(run_dir)) >= 3:
            break
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be killed: {proc.stdout.read()[-2000:]}")
        time.sleep(0.05)
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = torch.load(run_dir / "checkpoint.pt", weights_only=True)["episode"]
    assert 3 <= killed_at < total
    before = stored_transitions(run_dir)

    run("airl", run_dir, f"collector.episodes={total}", "resume=true", *tiny)
    rows = episodes(run_dir)
    assert [int(r["episode"]) for r in rows] == list(range(total))
    # The resumed run acted as an uninterrupted one does, episode for episode.
    uninterrupted = tmp_path / "uninterrupted"
    run("airl", uninterrupted, f"collector.episodes={total}", *tiny)
    # Every logged value, the losses of a fit that finished before the kill included.
    assert logged(run_dir) == logged(uninterrupted)
    # A background fit's losses are logged with the episode that waited for it: none for the
    # episode after the first planned one, which had no fit to wait for.
    value_logged = [r["losses/value"] != "" for r in episodes(uninterrupted)[2:]]
    assert value_logged == ([True] * 3 if not fit_while_acting else [True, False, True])
    assert "value_optimizer" in torch.load(run_dir / "checkpoint.pt", weights_only=True)
    # Every checkpointed transition is still there, and the resumed episodes added theirs.
    after = stored_transitions(run_dir)
    per_episode = len(before) // killed_at
    assert len(after) == total * per_episode == int(rows[-1]["frames"])
    torch.testing.assert_close(after[: len(before)]["observation"], before["observation"])
    torch.testing.assert_close(after[: len(before)]["action"], before["action"])


def test_evaluating_the_planner_does_not_change_what_the_agent_learns(tmp_path):
    tiny = [*TINY_AIRL, "collector.episodes=4", "eval.video=false"]
    run("airl", tmp_path / "eval", "eval.every=1", *tiny)
    run("airl", tmp_path / "plain", "eval.every=0", *tiny)
    evaluated, plain = logged(tmp_path / "eval"), logged(tmp_path / "plain")
    assert all(row["eval/return"] != "" for row in evaluated)
    training = [{k: v for k, v in r.items() if not k.startswith("eval/")} for r in evaluated]
    assert training == [{k: v for k, v in r.items() if not k.startswith("eval/")} for r in plain]


def test_a_folder_that_holds_a_run_is_never_started_over_or_resumed_with_other_settings(
    tmp_path,
):
    run_dir = tmp_path / "sac"
    run("sac", run_dir, "collector.episodes=1", *TINY_SAC)
    before = (run_dir / "episodes.csv").read_text(), (run_dir / "checkpoint.pt").read_bytes()
    out = failed_run("sac", run_dir, "collector.episodes=1", *TINY_SAC)
    assert "already holds a run" in out and "resume=true" in out
    out = failed_run("sac", run_dir, "collector.episodes=2", "resume=true", "seed=1", *TINY_SAC)
    assert "seed: 0 -> 1" in out
    after = (run_dir / "episodes.csv").read_text(), (run_dir / "checkpoint.pt").read_bytes()
    assert after == before


def test_a_resume_compares_what_the_run_reads_and_lists_what_its_config_lacks():
    from omegaconf import OmegaConf

    from recipes.common.run import config_changes

    saved = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    saved.pop("hydra", None)
    saved.value.enabled = False  # a part off in both runs: its settings are not read
    now = saved.copy()
    now.collector.episodes, now.tag = 500, "-longer"  # extending, renaming: allowed
    now.value.input_dims = [0]  # the terminal value is off in both
    assert config_changes(saved, now) == ([], [])
    now.world_model.nll_beta = 0.0
    now.value.enabled = True
    changes, _ = config_changes(saved, now)
    assert changes == [
        "value.enabled: False -> True",
        "value.input_dims: ['reward', 'object_minus_tool'] -> [0]",
        "world_model.nll_beta: 0.5 -> 0.0",
    ]
    older = saved.copy()
    del older.env["tactile_min_sigma"]  # a run from before the setting existed
    assert config_changes(older, saved) == ([], ["env.tactile_min_sigma = 0.0"])
    # A setting added at the value that computes what the code before it did is not missed;
    # at another value it is.
    saved.value.enabled = True
    before = saved.copy()
    del before.value["reset_each_episode"]
    assert saved.value.reset_each_episode is False
    assert config_changes(before, saved) == ([], [])
    saved.value.reset_each_episode = True
    assert config_changes(before, saved) == ([], ["value.reset_each_episode = True"])


def test_out_of_range_settings_are_refused_by_name_before_the_run_starts(tmp_path):
    out = failed_run(
        "airl",
        tmp_path / "airl",
        "collector.episodes=-1",
        "checkpoint.every=0",
        "value.pessimism=-1",
        "value.pessimism_over=members",
    )
    assert "collector.episodes=-1: must be an integer >= 0" in out
    assert "value.pessimism=-1: must be a finite number >= 0" in out
    assert "value.pessimism_over='members': must be one of value, return" in out
    assert "checkpoint.every=0: must be an integer >= 1" in out
    assert not (tmp_path / "airl" / "episodes.csv").exists()
    out = failed_run("sac", tmp_path / "sac", "network.activation=gelu")
    assert "network.activation='gelu': must be one of" in out


def test_the_state_only_ablation_builds_an_env_without_tactile_features():
    # recipes/compare.py's "airl-notactile": the observation is the state plus the relative
    # position, with no tactile entry left to exclude.
    from omegaconf import OmegaConf

    from recipes.common.envs import make_env

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml").env
    cfg.tactile_features = []
    env = make_env(cfg, seed=0)
    try:
        assert env.observation_spec["observation"].shape[-1] == 10 + 2
        assert env.rollout(2)["next", "observation"].shape == (2, 12)
    finally:
        env.close()


def test_naming_the_task_picks_its_observation_layout():
    from omegaconf import OmegaConf

    from recipes.common.envs import make_env, relative_position_features

    root = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    root.env.name = "ScrewNut"  # (descent, angle), five touch features, no object-tool pair
    env = make_env(root.env, seed=0)
    try:
        assert env.rollout(2)["next", "observation"].shape == (2, 2 + 5)
        assert relative_position_features(env) is None
    finally:
        env.close()
    assert root.planner.info_gain_dims is None


@pytest.mark.parametrize(
    "task, resolved",
    [
        # (tactile features, object-tool pairs, reward model's inputs, terminal value's inputs)
        ("PushBall", (["mu_x", "mu_y", "sigma"], [[6, 0], [7, 1]], [6, 7], [6, 7, 13, 14])),
        ("PushBox", (["mu_x", "mu_y", "sigma"], [[6, 0], [7, 1]], [6, 7], [6, 7, 14, 15])),
        # everything the agent has: null, as a list of every feature would say
        ("ScrewNut", (["mu_x", "mu_y", "sigma", "h_x", "h_y"], None, None, None)),
    ],
)
def test_one_config_serves_every_task_through_the_groups_each_declares(task, resolved):
    from omegaconf import OmegaConf

    from recipes.airl.train import PART_KEYS
    from recipes.common.envs import resolve_parts

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    cfg.env.name = task
    resolve_parts(cfg, PART_KEYS)
    got = (
        list(cfg.env.tactile_features),
        OmegaConf.to_container(cfg.env.relative_position) if cfg.env.relative_position else None,
        cfg.world_model.reward_input_dims and list(cfg.world_model.reward_input_dims),
        cfg.value.input_dims and list(cfg.value.input_dims),
    )
    assert got == resolved
    sac = OmegaConf.load(ROOT / "recipes" / "sac" / "config.yaml")
    sac.env.name = task
    resolve_parts(sac)
    assert list(sac.env.tactile_features) == resolved[0]
    pairs = sac.env.relative_position
    assert (OmegaConf.to_container(pairs) if pairs else None) == resolved[1]


def test_a_group_or_a_task_choice_an_env_lacks_is_refused_by_name():
    from omegaconf import OmegaConf

    from recipes.airl.train import PART_KEYS
    from recipes.common.envs import resolve_parts

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    cfg.env.name = "ScrewNut"
    cfg.world_model.reward_input_dims = ["object_position"]
    with pytest.raises(
        ValueError,
        match="world_model.reward_input_dims names a part "
        "'object_position'.*its parts: tool .*reward = \\[tool, touch\\]",
    ):
        resolve_parts(cfg, PART_KEYS)
    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    cfg.env.tactile_features = []  # no touch: the screwing task's reward group names it
    cfg.env.name = "ScrewNut"
    resolve_parts(cfg, PART_KEYS)
    assert cfg.world_model.reward_input_dims is None  # the tool alone: all there is
    # Where null means something else (the moved-object dims), every feature stays a list.
    from recipes.airl.train import MOVED_KEY

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    cfg.env.name = "ScrewNut"
    OmegaConf.update(cfg, MOVED_KEY, ["tool", "touch"])
    resolve_parts(cfg, PART_KEYS, (MOVED_KEY,))
    assert list(OmegaConf.select(cfg, MOVED_KEY)) == list(range(7))
    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    cfg.env.tactile_features = "paper"
    with pytest.raises(ValueError, match="a list of features or 'task'"):
        resolve_parts(cfg, PART_KEYS)


def test_the_contact_threshold_reaches_the_tactile_transform():
    # env.tactile_min_sigma, for a real sensor's drifting depth proxy (docs/hardware.md).
    from omegaconf import OmegaConf

    from recipes.common.envs import make_env
    from torchrl_airl.transforms import TactileFeatures

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml").env
    assert cfg.tactile_min_sigma == 0.0  # the simulated gel is flat without contact
    cfg.tactile_min_sigma = 5.0
    env = make_env(cfg, seed=0)
    try:
        found = [t for t in env.transform if isinstance(t, TactileFeatures)]
        assert [t.min_sigma for t in found] == [5.0]
    finally:
        env.close()


@pytest.mark.parametrize("tactile_features", [None, []])
def test_the_relative_position_is_an_exact_map_of_the_normalised_observation(tactile_features):
    # What the AIRL recipe's imagined rollouts set the object-minus-tool features from.
    from omegaconf import OmegaConf

    from recipes.common.envs import make_env, relative_position_features

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml").env
    if tactile_features is not None:
        cfg.tactile_features = tactile_features
    env = make_env(cfg, seed=0)
    try:
        derived = relative_position_features(env)
        obs = env.rollout(10)["next", "observation"]
    finally:
        env.close()
    assert list(derived.index) == [obs.shape[-1] - 2, obs.shape[-1] - 1]
    torch.testing.assert_close(
        obs[:, derived.index], obs @ derived.weight.T + derived.bias, atol=1e-5, rtol=1e-5
    )


def test_moved_transitions_make_up_the_configured_fraction_of_the_minibatches():
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from recipes.airl.builders import moved_sample_weights

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml")
    cfg.world_model.oversample_moved.fraction = 0.25
    cfg.world_model.oversample_moved.dims = [6, 7]  # PushBall's object_position
    scale = torch.full((15,), 0.1)  # normalised units -> metres
    obs = torch.zeros(100, 15)
    nxt = obs.clone()
    nxt[:5, 6] = 0.5  # 5 transitions moved the object 5 cm in x
    nxt[5:10, 7] = 0.05  # 5 moved it 5 mm in y: below the 1 cm threshold
    data = TensorDict({"observation": obs, "next": {"observation": nxt}}, [100])
    weights = moved_sample_weights(cfg, data, scale)
    torch.testing.assert_close(weights[:5].sum(), torch.tensor(0.25))
    torch.testing.assert_close(weights.sum(), torch.tensor(1.0))
    assert weights[5:10].eq(weights[50]).all()
    cfg.world_model.oversample_moved.fraction = 0.04  # already 5 %: uniform
    assert moved_sample_weights(cfg, data, scale) is None
    cfg.world_model.oversample_moved.fraction = 0.0
    assert moved_sample_weights(cfg, data, scale) is None


def test_pooled_touch_sees_a_push_that_the_decision_instants_miss():
    # env.tactile_pool=max: the same episode (state) with the deepest indentation of each
    # decision's four steps instead of the last step's.
    from omegaconf import OmegaConf

    from recipes.common.envs import make_env

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml").env
    push = torch.tensor([1.0, 0.0, 0.0])  # full forward: the pad runs into the ball
    forward = TensorDictModule(lambda obs: push, ["observation"], ["action"])
    sigma, states = {}, {}
    for pool in ["last", "max"]:
        cfg.tactile_pool = pool
        env = make_env(cfg, seed=5001, obs_loc=torch.zeros(15), obs_scale=torch.ones(15))
        try:
            obs = env.rollout(20, forward)["next", "observation"]
        finally:
            env.close()
        states[pool], sigma[pool] = obs[:, :10], obs[:, 12]
    torch.testing.assert_close(states["max"], states["last"])
    assert (sigma["max"] >= sigma["last"]).all()
    assert (sigma["max"] > 0).sum() > (sigma["last"] > 0).sum() > 0
    cfg.tactile_pool = "min"
    with pytest.raises(ValueError, match="tactile_pool"):
        make_env(cfg, seed=0)


def test_an_episode_that_ends_early_is_scored_without_the_next_episodes_steps():
    # A collector batch of one episode's length runs on past a termination (the ball fell off
    # the slope) into a reset: those steps are stored, but they are not the episode's.
    from tensordict import TensorDict

    from recipes.common.evaluation import episode_outcome

    def batch(done_at):
        done = torch.zeros(5, 1, dtype=torch.bool)
        if done_at is not None:
            done[done_at] = True
        success = torch.tensor([[False], [False], [True], [False], [True]])
        reward = torch.tensor([[1.0], [1.0], [1.0], [5.0], [5.0]])
        nxt = {"done": done, "reward": reward, "is_success": success}
        return TensorDict({"next": nxt}, [5])

    assert episode_outcome(batch(done_at=2)) == (3.0, True)
    assert episode_outcome(batch(done_at=1)) == (2.0, False)
    assert episode_outcome(batch(done_at=None)) == (13.0, True)
    assert episode_outcome(batch(done_at=2).unsqueeze(0)) == (3.0, True)  # a batched env's [1, T]


@pytest.mark.parametrize("env_name", ["PushBall", "PushBox"])
def test_the_reflection_maps_an_episode_start_to_its_mirror_image(env_name):
    # The reflection the AIRL recipe builds from the env's declared symmetry must name every
    # lateral feature of the observation: state, touch (mu_x) and object minus pad. Three
    # random steps from mirrored starts, before the pad reaches the object, are each other's
    # mirror images in all of them.
    import gymnasium as gym
    import numpy as np
    from omegaconf import OmegaConf

    from recipes.common.envs import make_env, observation_reflection, relative_position_pairs
    from torchrl_airl.tactile import depth_moments

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml").env
    cfg.name = env_name
    state_dim = 10 if env_name == "PushBall" else 11
    dim = state_dim + 3 + 2
    env = make_env(cfg, 0, torch.zeros(dim), torch.ones(dim))
    reflection = observation_reflection(cfg, env, probability=0.5)
    env.close()
    if env_name == "PushBall":  # pinned: the lateral state entries, mu_x, the relative y
        assert reflection.obs_dims == [1, 2, 4, 5, 7, 9, 10, 14]
        assert reflection.obs_centres.tolist() == [0, 0, 0, 0, 0, 0, 0.5, 0]
    assert reflection.action_dims == [1, 2] and reflection.probability == 0.5

    gym_env = gym.make(f"TactileAIRL/{env_name}-v0")
    actions = np.random.default_rng(1).uniform(-1, 1, (3, 3)).astype(np.float32)
    observations = []
    for y0, sign in ((0.2, 1.0), (-0.2, -1.0)):
        obs, _ = gym_env.reset(seed=0, options={"start_y": y0})
        for a in actions:
            obs, *_ = gym_env.step(a * np.array([1.0, sign, sign], np.float32))
        state = torch.as_tensor(obs["state"])
        touch = depth_moments(torch.as_tensor(obs["tactile_depth"]))
        relative = torch.stack([state[a] - state[b] for a, b in relative_position_pairs(env)])
        observations.append(torch.cat([state, touch, relative]).float())
    gym_env.close()
    right, left = observations
    assert right.shape[0] == dim
    assert (right[[1, 7, -1]].abs() > 1e-3).all()  # lateral features that are not yet zero
    td = TensorDict(
        {
            "observation": right[None],
            "action": torch.zeros(1, 3),
            "next": {"observation": right[None]},
        },
        [1],
    )
    torch.testing.assert_close(reflection.reflect(td)["observation"][0], left, atol=2e-3, rtol=0)


def test_tasks_without_a_mirror_symmetry_get_no_reflection():
    from omegaconf import OmegaConf

    from recipes.common.envs import make_env, observation_reflection

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml").env
    cfg.name, cfg.relative_position = "ScrewNut", None
    env = make_env(cfg, 0, torch.zeros(14), torch.ones(14))
    assert observation_reflection(cfg, env, probability=0.5) is None
    env.close()


def recipe_config(method: str, *overrides: str):
    """The recipe's config as Hydra composes it for ``python -m recipes.<method>.train``."""
    from hydra import compose, initialize_config_module

    with initialize_config_module(f"recipes.{method}", version_base="1.3"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize("method", ["airl", "sac"])
def test_each_tasks_keywords_are_in_the_config_with_their_defaults(method):
    import inspect

    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    from recipes.common.checks import task_kwargs, task_kwargs_problems

    cfg = recipe_config(method)
    listed = dict(cfg.env.kwargs)
    for name in ("PushBall", "PushBox", "ScrewNut"):
        creator = load_env_creator(gym.spec(f"TactileAIRL/{name}-v0").entry_point)
        for key, p in inspect.signature(creator).parameters.items():
            if key != "render_mode":
                default = list(p.default) if isinstance(p.default, tuple) else p.default
                assert listed[key] == default, (name, key)
    # A plain override of a task's own keyword; another task's keywords stay out of its env.
    cfg = recipe_config(method, "env.kwargs.slope_deg=14")
    assert task_kwargs(cfg.env)["slope_deg"] == 14 and task_kwargs_problems(cfg.env) == []
    cfg = recipe_config(method, "env.name=ScrewNut")
    assert "slope_deg" not in task_kwargs(cfg.env) and task_kwargs_problems(cfg.env) == []
    cfg = recipe_config(method, "env.name=ScrewNut", "env.kwargs.slope_deg=14")
    (problem,) = task_kwargs_problems(cfg.env)
    assert problem.startswith("env.kwargs.slope_deg=14: not a keyword of TactileAIRL/ScrewNut-v0")
    assert "pitch_range_mm" in problem


def test_bad_task_keywords_are_named_before_anything_is_built_and_leave_no_folder(tmp_path):
    run_dir = tmp_path / "airl"
    out = failed_run("airl", run_dir, "env.kwargs.reward_type=spars", "env.kwargs.slope_deg=30")
    assert "env.kwargs.reward_type='spars': must be one of ['dense', 'sparse']" in out
    assert "env.kwargs.slope_deg=30: must be a number of degrees in [2.0, 20.0]" in out
    assert "Traceback" not in out
    assert not run_dir.exists()  # Hydra's output folder went with the refusal


def test_a_run_with_only_random_episodes_says_so():
    from recipes.common.checks import warn_if_all_random

    for method, key, count in (
        ("airl", "collector.seed_episodes", 5),
        ("sac", "collector.init_random_episodes", 10),
    ):
        cfg = recipe_config(method, f"collector.episodes={count}")
        with pytest.warns(UserWarning, match=rf"collector.episodes={count} <= {key}={count}"):
            warn_if_all_random(cfg, key, "learner")
        cfg = recipe_config(method, f"collector.episodes={count + 1}")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            warn_if_all_random(cfg, key, "learner")


def test_a_second_holder_of_a_run_folder_is_refused_naming_the_first(tmp_path):
    from recipes.common.run import RunLock

    run_dir = tmp_path / "run"
    first = RunLock(run_dir)
    with pytest.raises(SystemExit, match=rf"in use by process {os.getpid()}\b"):
        RunLock(run_dir)
    first.release()
    RunLock(run_dir).release()  # free again
    # Another process holding it.
    script = (
        "import sys; from pathlib import Path; from recipes.common.run import RunLock; "
        f"lock = RunLock(Path({str(run_dir)!r})); print('held', flush=True); sys.stdin.read()"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", script],
        env=ENV,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(SystemExit, match=rf"in use by process {holder.pid}\b"):
            RunLock(run_dir)
    finally:
        holder.communicate("")
    RunLock(run_dir).release()


def test_a_resume_started_while_the_run_runs_is_refused(tmp_path):
    from recipes.common.run import RunLock

    run_dir = tmp_path / "sac"
    run("sac", run_dir, "collector.episodes=1", *TINY_SAC)
    lock = RunLock(run_dir)  # as a running process holds it
    try:
        out = failed_run("sac", run_dir, "collector.episodes=2", "resume=true", *TINY_SAC)
    finally:
        lock.release()
    assert f"in use by process {os.getpid()}" in out
    assert [int(r["episode"]) for r in episodes(run_dir)] == [0]


@pytest.mark.parametrize("backend", ["csv", "tensorboard"])
def test_a_logger_backend_writes_into_the_run_folder_itself(tmp_path, backend):
    from omegaconf import OmegaConf

    from recipes.common.log import EpisodeLog

    run_dir = tmp_path / "seed0"
    run_dir.mkdir()
    cfg = OmegaConf.create({"logger": {"backend": backend}})
    log = EpisodeLog(run_dir, cfg, ["return"])
    log.log({"episode": 0, "return": 1.5})
    log.backend.experiment.flush() if backend == "tensorboard" else None
    assert not (run_dir / "seed0").exists()
    if backend == "csv":
        assert (run_dir / "scalars" / "return.csv").read_text().strip() == "0,1.5"
    else:
        assert list(run_dir.glob("events.out.tfevents.*"))


def test_the_learning_curve_marks_the_random_episodes_and_shows_the_evaluations(tmp_path):
    from recipes.common.plots import learning_curve_figure, plot_learning_curve

    fields = ["episode", "return", "success", "eval/return", "eval/success"]
    with (tmp_path / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, restval="")
        writer.writeheader()
        for k in range(7):
            evaluated = {"eval/return": 2.0 * k, "eval/success": 1} if k in (3, 6) else {}
            writer.writerow({"episode": k, "return": float(k), "success": k % 2, **evaluated})
    fig = learning_curve_figure(tmp_path, random_episodes=2)
    returns, success = fig.axes
    ticks = success.get_xticks()
    assert len(ticks) > 1 and all(float(t).is_integer() for t in ticks)
    for ax in fig.axes:
        vertical = [ln for ln in ax.get_lines() if list(ln.get_xdata()) == [1.5, 1.5]]
        assert len(vertical) == 1  # the last random episode is 1, the first planned 2
    (evaluation,) = [ln for ln in returns.get_lines() if ln.get_label() == "evaluation"]
    assert list(evaluation.get_xdata()) == [3, 6] and list(evaluation.get_ydata()) == [6.0, 12.0]
    assert plot_learning_curve(tmp_path, random_episodes=2).stat().st_size > 1000


def test_a_checkpoint_cannot_run_code(tmp_path):
    import pickle

    from recipes.common.run import load_checkpoint

    class Payload:
        def __reduce__(self):
            return (print, ("ran",))

    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
    buffer.extend(TensorDict({"observation": torch.zeros(3, 2)}, [3]))
    buffer.dumps(tmp_path / "buffer_00001")
    torch.save(
        {"episode": 1, "buffer_dir": "buffer_00001", "x": Payload()}, tmp_path / "checkpoint.pt"
    )
    with pytest.raises(pickle.UnpicklingError):
        load_checkpoint(tmp_path, buffer)
    torch.save({"episode": 1, "buffer_dir": "buffer_00001"}, tmp_path / "checkpoint.pt")
    assert load_checkpoint(tmp_path, buffer)["episode"] == 1  # tensors and containers load
    (tmp_path / "buffer_00001" / "prefetch.pkl").write_bytes(pickle.dumps(Payload()))
    with pytest.raises(SystemExit, match="holds pickled objects.*prefetch.pkl"):
        load_checkpoint(tmp_path, buffer)
    torch.save({"episode": 1, "buffer_dir": "../elsewhere"}, tmp_path / "checkpoint.pt")
    with pytest.raises(SystemExit, match="outside its run folder"):
        load_checkpoint(tmp_path, buffer)


def test_the_prior_clones_the_successful_episodes_up_to_their_end():
    from recipes.airl.builders import success_weights

    def batch(success_at: int | None, done_at: int | None) -> TensorDict:
        done = torch.zeros(4, 1, dtype=torch.bool)
        success = torch.zeros(4, 1, dtype=torch.bool)
        if done_at is not None:
            done[done_at] = True
        if success_at is not None:
            success[success_at:] = True
        return TensorDict({"next": {"done": done, "is_success": success}}, [4])

    # Episode 0 fails, 1 succeeds at its time limit, 2 ends early in the goal at step 1 and
    # its batch runs on into a new episode (steps 2-3, not its own).
    data = torch.cat([batch(None, None), batch(3, 3), batch(1, 1)])
    assert success_weights(data, 4).tolist() == [0] * 4 + [1] * 4 + [1, 1, 0, 0]
    assert success_weights(batch(None, None), 4) is None


def test_the_goal_frame_value_reads_the_push_task_and_is_refused_on_a_task_without_a_goal(
    tmp_path,
):
    from omegaconf import OmegaConf

    from recipes.common.envs import goal_frame, make_env

    cfg = OmegaConf.load(ROOT / "recipes" / "airl" / "config.yaml").env
    cfg.name = "PushBox"
    cfg.id = "TactileAIRL/PushBox-v0"
    env = make_env(cfg, seed=0)
    try:
        obs = env.reset()["observation"]
        norm = env.transform[-1]  # the ObservationNorm, last
        raw = obs * norm.scale + norm.loc
        obj, tool = raw[6:8], raw[0:2]  # envs/push.py state_parts
        to_goal = torch.tensor([0.6, 0.0]) - obj
        features = goal_frame(env)(obs)
        assert features[0].item() == pytest.approx(to_goal.norm().item(), abs=1e-5)
        along = ((tool - obj) * to_goal / to_goal.norm()).sum()
        assert features[1].item() == pytest.approx(along.item(), abs=1e-5)
    finally:
        env.close()
    out = failed_run("airl", tmp_path / "screw", "env.name=ScrewNut", "value.features=goal_frame")
    assert "value.features=goal_frame needs a task that declares a goal_position" in out
    assert "ScrewNutEnv declares no goal_position" in out
    assert not (tmp_path / "screw").exists()


def test_a_part_the_task_lacks_is_a_config_error_that_leaves_no_run_folder(tmp_path):
    out = failed_run("airl", tmp_path / "airl", "world_model.reward_input_dims=[goal]")
    assert "config error: world_model.reward_input_dims names a part 'goal'" in out
    assert "object_position [6, 7]" in out  # the parts the task declares
    assert "Traceback" not in out
    assert not (tmp_path / "airl").exists()
    out = failed_run("sac", tmp_path / "sac", "env.relative_position=[tool_position,goal]")
    assert "config error: env.relative_position names a part 'goal'" in out
    assert not (tmp_path / "sac").exists()
