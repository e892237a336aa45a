"""What the AIRL and SAC recipes share, so that they compare fairly: env, logging, checkpoints.

Both recipes build their env with :func:`make_env`: ``GymEnv(id)`` (with the action repeat), the
:class:`~torchrl_airl.transforms.TactileFeatures` transform, concatenation of the state and the
tactile features into ``observation``, a fixed affine normalisation of it, and the images dropped
so that replay buffers hold vectors only.
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import shutil
import subprocess
import time
import uuid
import warnings
from pathlib import Path

import numpy as np
import torch
import tqdm
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import (
    CatTensors,
    Compose,
    DoubleToFloat,
    ExcludeTransform,
    GymEnv,
    InitTracker,
    ObservationNorm,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
)
from torchrl.envs.gym_like import BaseInfoDictReader

import tactile_airl_envs  # noqa: F401  (registers the TactileAIRL/* ids)
from torchrl_airl.symmetry import Reflection
from torchrl_airl.tactile import COLUMN_FLIP_CENTRES
from torchrl_airl.transforms import ActionRepeat, TactileFeatures
from torchrl_airl.world_model import DerivedFeatures

# Nominal location and scale of each tactile feature, used in place of statistics of random
# rollouts: random actions rarely touch the object, so the measured spread of the features would be
# about zero and normalising by it would blow up the first real contact. mu is a fraction of the
# pad (0.5 without contact); sigma, in mm x pixels at 64x64, reaches a few hundred while a scripted
# pusher pushes the ball (measured: 170-820 peak over three episodes); the flow entropies are a
# few nats (docs/tactile.md); the signed shear, in pixels, is +-0.5 at ScrewNut's slip limit
# (64x64) and swings by +-4 while the GelSight recording slides (240x320).
TACTILE_NORM = {
    "mu_x": (0.5, 0.5),
    "mu_y": (0.5, 0.5),
    "sigma": (0.0, 200.0),
    "h_x": (0.0, 2.0),
    "h_y": (0.0, 2.0),
    "shear_x": (0.0, 0.5),
    "shear_y": (0.0, 0.5),
}
# Floor of the state normalisation scale: a coordinate that a random rollout barely moves (the
# object's velocity before any contact) would otherwise be divided by ~0.
STATE_SCALE_FLOOR = 0.05


class RelativePosition(Transform):
    """Appends ``obs[..., i] - obs[..., j]`` for each pair (i, j) to the ``observation``.

    Contact, and so the object's motion, depends on where the object is relative to the tool; a
    model sees that directly instead of having to learn the difference of two inputs.
    """

    def __init__(self, pairs, key: str = "observation"):
        super().__init__(in_keys=[key], out_keys=[key])
        self.pairs = [tuple(p) for p in pairs]
        self._i = torch.tensor([p[0] for p in self.pairs], dtype=torch.long)
        self._j = torch.tensor([p[1] for p in self.pairs], dtype=torch.long)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.cat([obs, obs[..., self._i] - obs[..., self._j]], dim=-1)

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        spec = observation_spec[self.in_keys[0]]
        observation_spec[self.in_keys[0]] = Unbounded(
            shape=(*spec.shape[:-1], spec.shape[-1] + len(self.pairs)),
            dtype=spec.dtype,
            device=spec.device,
        )
        return observation_spec


def relative_position_features(env: TransformedEnv, pairs) -> DerivedFeatures | None:
    """:class:`RelativePosition`'s features as an affine map of the normalised ``observation``.

    ``make_env`` appends them last and normalises after: with ``o = (x - loc) / scale``, the
    feature ``x_i = x_a - x_b`` is ``o_i = (scale_a o_a - scale_b o_b + loc_a - loc_b - loc_i)
    / scale_i``.
    """
    if not pairs:
        return None
    norm = next(t for t in env.transform if isinstance(t, ObservationNorm))
    loc, scale = norm.loc.detach().cpu(), norm.scale.detach().cpu()
    dim, k = loc.shape[-1], len(pairs)
    index = list(range(dim - k, dim))
    weight, bias = torch.zeros(k, dim), torch.zeros(k)
    for row, (i, (a, b)) in enumerate(zip(index, pairs, strict=True)):
        weight[row, a], weight[row, b] = scale[a] / scale[i], -scale[b] / scale[i]
        bias[row] = (loc[a] - loc[b] - loc[i]) / scale[i]
    return DerivedFeatures(index, weight, bias)


class SuccessReader(BaseInfoDictReader):
    """Reads the task's ``info["is_success"]`` (a Python bool) into an ``is_success`` entry."""

    def __call__(self, info_dict, tensordict):
        success = bool(info_dict.get("is_success", False))
        return tensordict.set("is_success", torch.tensor([success]))

    @property
    def info_spec(self):
        return Composite({"is_success": Binary(1, shape=(1,), dtype=torch.bool)}, shape=())


def tactile_pool(cfg: DictConfig) -> str:
    """``env.tactile_pool``: ``"last"`` (the decision instant's touch) or ``"max"``."""
    pool = cfg.get("tactile_pool", "last")
    if pool not in ("last", "max"):
        raise ValueError(f"env.tactile_pool must be 'last' or 'max', got {pool!r}")
    return pool


def observation_reflection(
    cfg: DictConfig, env: TransformedEnv, probability: float
) -> Reflection | None:
    """The task's mirror symmetry on :func:`make_env`'s raw observation, ``None`` if it has none.

    The Gymnasium env declares it (``mirror_symmetry``: the state entries and actions that
    change sign, and whether the tactile images' columns reverse); this maps it onto
    ``[state, tactile features, relative positions]``. A relative position ``x_a - x_b``
    changes sign when both of its entries do.
    """
    mirror = getattr(env.base_env._env.unwrapped, "mirror_symmetry", None)
    if not mirror:
        return None
    state = set(mirror["state"])
    dims, centres = sorted(state), [0.0] * len(state)
    state_dim = env.base_env.observation_spec["observation"].shape[-1]
    features = list(cfg.tactile_features)
    if mirror.get("tactile_columns"):
        for i, name in enumerate(features):
            if name in COLUMN_FLIP_CENTRES:
                dims.append(state_dim + i)
                centres.append(COLUMN_FLIP_CENTRES[name])
    for k, (a, b) in enumerate(cfg.get("relative_position") or []):
        if a in state and b in state:
            dims.append(state_dim + len(features) + k)
            centres.append(0.0)
        elif a in state or b in state:
            raise ValueError(
                f"relative_position ({a}, {b}): one entry changes sign under the task's mirror "
                "and the other does not, so their difference has no mirror image"
            )
    return Reflection(dims, centres, mirror["action"], probability=probability)


def make_base_env(cfg: DictConfig, from_pixels: bool = False) -> GymEnv:
    """The Gymnasium task as a TorchRL env, with ``is_success`` read.

    It repeats each action ``env.action_repeat`` times itself unless the touch is pooled over
    the repeated steps (``env.tactile_pool=max``): :func:`make_env` then repeats with
    :class:`~torchrl_airl.transforms.ActionRepeat`.
    """
    kwargs = dict(OmegaConf.to_container(cfg.kwargs, resolve=True)) if "kwargs" in cfg else {}
    if from_pixels:
        kwargs["render_mode"] = "rgb_array"
    env = GymEnv(
        cfg.id,
        frame_skip=cfg.action_repeat if tactile_pool(cfg) == "last" else 1,
        from_pixels=from_pixels,
        pixels_only=False,
        **kwargs,
    )
    env.set_info_dict_reader(SuccessReader())
    return env


def make_env(
    cfg: DictConfig,
    seed: int,
    obs_loc: torch.Tensor | None = None,
    obs_scale: torch.Tensor | None = None,
    from_pixels: bool = False,
) -> TransformedEnv:
    """``GymEnv`` + tactile features + ``observation`` = [state, tactile features], normalised.

    ``obs_loc``/``obs_scale`` fix the normalisation; when omitted they are measured with
    :func:`observation_stats` (and should then be saved with the run, see the recipes).
    """
    features = tuple(cfg.tactile_features)
    transforms = []
    if tactile_pool(cfg) == "max":
        transforms.append(ActionRepeat(cfg.action_repeat, pool={"tactile_depth": "max"}))
    # TorchRL's GymEnv reads a Dict observation's "state" entry as "observation".
    in_keys = ["observation"]
    if features:
        # A real sensor's depth proxy drifts without contact: below min_sigma it is no contact.
        min_sigma = cfg.get("tactile_min_sigma", 0.0)
        transforms.append(TactileFeatures(features=features, min_sigma=min_sigma))
        in_keys.append("tactile_features")
    transforms += [
        CatTensors(in_keys=in_keys, out_key="observation", del_keys=False),
        ExcludeTransform(
            "tactile_depth", "tactile_rgb", *(["tactile_features"] if features else [])
        ),
    ]
    if cfg.get("relative_position"):
        transforms.append(RelativePosition(cfg.relative_position))
    transforms += [
        DoubleToFloat(),
        RewardSum(),
        StepCounter(),
        InitTracker(),  # `is_init` restarts the planner's warm start at each episode
    ]
    env = TransformedEnv(make_base_env(cfg, from_pixels=from_pixels), Compose(*transforms))
    if obs_loc is None or obs_scale is None:
        obs_loc, obs_scale = observation_stats(env, cfg, seed)
    env.append_transform(
        ObservationNorm(loc=obs_loc, scale=obs_scale, in_keys=["observation"], standard_normal=True)
    )
    env.set_seed(seed)
    return env


def make_collector(env, policy, frames_per_episode: int) -> Collector:
    """One batch = one episode: the collector resets at each batch, so batches align with them."""
    return Collector(
        env, policy, frames_per_batch=frames_per_episode, total_frames=-1, reset_at_each_iter=True
    )


def observation_stats(env: TransformedEnv, cfg: DictConfig, seed: int, episodes: int = 10):
    """Location and scale of ``observation``: state from random rollouts, tactile nominal."""
    env.set_seed(seed + 10_000)  # its own stream: the run's episodes stay those of `seed`
    with torch.no_grad():
        data = torch.cat(
            [env.rollout(10_000, break_when_any_done=True)["observation"] for _ in range(episodes)]
        )
    features = tuple(cfg.tactile_features)
    n_state = data.shape[-1] - len(features) - len(cfg.get("relative_position") or [])
    loc = data.mean(0)
    scale = data.std(0).clamp_min(STATE_SCALE_FLOOR)
    for i, name in enumerate(features):
        loc[n_state + i], scale[n_state + i] = TACTILE_NORM[name]
    return loc, scale


def episode_outcome(batch) -> tuple[float, bool]:
    """Return and success of the episode a batch starts with (success: the object in the goal
    region at the episode's end).

    A collector batch holds one episode's worth of steps. When the episode ends early (the
    object fell off the slope's low edge) the collector resets and the batch runs on into a
    new episode: those steps are stored as transitions, but they are not this episode's.
    """
    batch = batch.reshape(-1)
    done = batch["next", "done"].reshape(len(batch), -1).any(-1).nonzero()
    episode = batch[: int(done[0]) + 1] if len(done) else batch
    return episode["next", "reward"].sum().item(), bool(episode["next", "is_success"][-1].all())


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (libraries draw from the global generator)
    torch.manual_seed(seed)


def rng_state() -> dict:
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002
        "torch": torch.get_rng_state(),
    }


def set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])


def git_commit() -> str:
    try:
        root = Path(__file__).resolve().parents[1]
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
        ).stdout.strip()
        return (
            out.stdout.strip() + ("-dirty" if dirty else "") if out.returncode == 0 else "unknown"
        )
    except OSError:
        return "unknown"


class EpisodeLog:
    """One CSV row per episode in the run folder, plus optional wandb / TensorBoard via TorchRL.

    The CSV is appended to and flushed after every row, so a killed run keeps what it logged; on
    resume the rows past the checkpoint are dropped so the log matches the restored state.
    """

    def __init__(
        self,
        run_dir: Path,
        cfg: DictConfig,
        fields: list[str],
        resume_episode: int | None = None,
    ):
        self.path = run_dir / "episodes.csv"
        self.fields = ["episode", *[f for f in fields if f != "episode"]]
        rows = []
        if resume_episode is not None and self.path.exists():
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["episode"]) < resume_episode]
        with self.path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fields, restval="")
            writer.writeheader()
            writer.writerows(rows)
        self.backend = None
        if cfg.logger.backend:
            from torchrl.record.loggers import get_logger

            extra = {}
            if cfg.logger.backend == "wandb":
                os.environ.setdefault("WANDB_MODE", cfg.logger.wandb_mode)
                # One wandb run per run folder: a resumed run logs on into the run it started.
                id_file = run_dir / "wandb_id.txt"
                if resume_episode is None or not id_file.exists():
                    id_file.write_text(uuid.uuid4().hex[:12])
                run_id = id_file.read_text().strip()
                extra["wandb_kwargs"] = {"project": cfg.logger.project, "id": run_id}
            self.backend = get_logger(
                cfg.logger.backend,
                logger_name=str(run_dir),
                experiment_name=run_dir.name,
                **extra,
            )
            if cfg.logger.backend == "wandb":  # so that runs can be told apart and filtered
                self.backend.log_hparams(OmegaConf.to_container(cfg, resolve=True))

    def log(self, row: dict) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields, restval="").writerow(row)
        if self.backend is not None:
            step = int(row["episode"])
            for key, value in row.items():
                if isinstance(value, int | float) and key != "episode":
                    self.backend.log_scalar(key, value, step=step)


def save_checkpoint(run_dir: Path, state: dict, buffer) -> None:
    """Save ``state`` and the replay buffer so that a kill at any moment leaves a usable pair.

    The buffer goes to a new folder named in the checkpoint and written before it; the checkpoint
    file is replaced atomically; older buffer folders are removed only after that.
    """
    buffer_dir = f"buffer_{state['episode']:05d}"
    shutil.rmtree(run_dir / buffer_dir, ignore_errors=True)
    buffer.dumps(run_dir / buffer_dir)
    tmp = run_dir / "checkpoint.tmp"
    torch.save({**state, "buffer_dir": buffer_dir}, tmp)
    os.replace(tmp, run_dir / "checkpoint.pt")
    for old in run_dir.glob("buffer_*"):
        if old.name != buffer_dir:
            shutil.rmtree(old, ignore_errors=True)


# Settings a resumed run may change: how long it runs and how it reports, not what it learns.
# (``tag`` only names the run folder; ``tasks`` is read through the resolved keys it feeds.)
RESUMABLE_CHANGES = (
    "resume",
    "threads",
    "tag",
    "tasks.",
    "collector.episodes",
    "logger.",
    "eval.",
    "checkpoint.",
)


def _flat(cfg: DictConfig) -> dict:
    out = {}

    def walk(node, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}{key}.")
        else:
            out[prefix[:-1]] = node

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    return out


def _ignored(key: str, old: dict, new: dict) -> bool:
    if key.startswith(RESUMABLE_CHANGES):
        return True
    # A part switched off in both configs (the terminal value) reads none of its settings.
    section = key.split(".", 1)[0]
    enabled = f"{section}.enabled"
    return old.get(enabled) is False and new.get(enabled) is False


def config_changes(saved: DictConfig, cfg: DictConfig) -> tuple[list[str], list[str]]:
    """Settings of a resumed run: ``key: saved -> now`` changes it may not make, and the
    ``key = now`` settings its saved config lacks (added to the recipe since it started)."""
    old, new = _flat(saved), _flat(cfg)
    changes = [
        f"{key}: {old[key]!r} -> {new[key]!r}"
        for key in sorted(old.keys() & new.keys())
        if old[key] != new[key] and not _ignored(key, old, new)
    ]
    added = [
        f"{key} = {new[key]!r}"
        for key in sorted(new.keys() - old.keys())
        if not _ignored(key, old, new)
    ]
    return changes, added


def check_config(cfg: DictConfig, rules: dict) -> None:
    """Refuse a config whose values are out of range: ``rules`` maps a key to (test, meaning)."""
    tasks = cfg.get("tasks")
    if tasks is not None and cfg.env.name not in tasks:
        raise SystemExit(f"config error: env.name={cfg.env.name!r}: must be one of {list(tasks)}")
    problems = []
    for key, (test, meaning) in rules.items():
        value = OmegaConf.select(cfg, key)
        ok = False
        try:
            ok = bool(test(value))
        except TypeError:
            pass
        if not ok:
            problems.append(f"{key}={value!r}: must be {meaning}")
    if problems:
        raise SystemExit("config error: " + "; ".join(problems))


def is_int(lo: int):
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= lo


# Both recipes' settings with the same meaning.
COMMON_RULES = {
    "collector.episodes": (is_int(0), "an integer >= 0"),
    "checkpoint.every": (is_int(1), "an integer >= 1"),
    "eval.every": (is_int(0), "an integer >= 0 (0: never)"),
    "eval.episodes": (is_int(1), "an integer >= 1"),
    "env.action_repeat": (is_int(1), "an integer >= 1"),
    "replay_buffer.size": (is_int(1), "an integer >= 1"),
}


def open_run(cfg: DictConfig, buffer) -> tuple[Path, dict | None]:
    """The run folder and its checkpoint (``None``: start at episode 0), checked for mistakes.

    A folder that already holds a run is never started over (that would delete its
    checkpoint and replay buffer): without ``resume=true`` it is refused. A resumed run must
    have the settings it was started with, apart from ``RESUMABLE_CHANGES``.
    """
    run_dir = Path(to_absolute_path(cfg.logger.run_dir))
    held = [name for name in ("checkpoint.pt", "episodes.csv") if (run_dir / name).exists()]
    if held and not cfg.resume:
        raise SystemExit(
            f"{run_dir} already holds a run ({', '.join(held)}): resume=true continues it; to "
            "start over, remove the folder or choose another logger.run_dir"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    state = load_checkpoint(run_dir, buffer) if cfg.resume else None
    if state is not None and (run_dir / "config.yaml").exists():
        changes, added = config_changes(OmegaConf.load(run_dir / "config.yaml"), cfg)
        if changes:
            raise SystemExit(
                f"cannot resume {run_dir} with other settings than it ran with: "
                + "; ".join(changes)
            )
        if added:
            # Not refused: such a run could never be resumed. Whether today's value is what
            # the older code did is for the user to judge, so it is said loudly.
            warnings.warn(
                f"resuming {run_dir}, started before these settings existed; they take "
                "today's values: " + "; ".join(added),
                stacklevel=2,
            )
    if state is not None:
        print(f"resuming {run_dir} at episode {state['episode']}")
    elif cfg.resume:
        print(f"no checkpoint in {run_dir}: starting at episode 0")
    return run_dir, state


def load_checkpoint(run_dir: Path, buffer) -> dict | None:
    """The last checkpoint of ``run_dir`` (its buffer loaded into ``buffer``), or None."""
    path = run_dir / "checkpoint.pt"
    if not path.exists():
        return None
    state = torch.load(path, weights_only=False)
    buffer.loads(run_dir / state["buffer_dir"])
    return state


def episode_frames(env, action_repeat: int) -> int:
    """Decisions per episode: the task's time limit over the action repeat."""
    return math.ceil(env.base_env._env.spec.max_episode_steps / action_repeat)


def plot_learning_curve(run_dir: Path, window: int = 10) -> Path:
    """Episode return and success, raw and over a sliding window, from the run's episodes.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with (run_dir / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    ep = np.array([int(r["episode"]) for r in rows])
    ret = np.array([float(r["return"]) for r in rows])
    success = np.array([float(r["success"]) for r in rows])
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    ax1.plot(ep, ret, alpha=0.3, label="episode")
    ax1.plot(ep, sliding_mean(ret, window), label=f"{window}-episode mean")
    ax1.set_ylabel("return")
    ax1.legend()
    ax2.plot(ep, sliding_mean(success, window))
    ax2.set_ylabel(f"success ({window}-ep window)")
    ax2.set_xlabel("episode")
    ax2.set_ylim(-0.05, 1.05)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.suptitle(run_dir.parent.name + " / " + run_dir.name)
    fig.tight_layout()
    out = run_dir / "learning_curve.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def learning_curve_table(run_dir: Path, block: int = 10) -> str:
    """The learning curve as text: mean return and success rate per block of episodes."""
    with (run_dir / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    lines = ["episodes   mean return   success rate"]
    for start in range(0, len(rows), block):
        chunk = rows[start : start + block]
        ret = np.mean([float(r["return"]) for r in chunk])
        success = np.mean([float(r["success"]) for r in chunk])
        lines.append(f"{start:4d}-{start + len(chunk) - 1:<4d}  {ret:11.2f}   {success:12.0%}")
    return "\n".join(lines)


COMMITS_FILE = "commits.txt"


def record_commit(run_dir: Path, resume: bool) -> None:
    """Note the code a run (or its resumed part) starts with: one line per start.

    The summary's ``commit`` is read from here at the end, so that a run during which the
    repository moved on still names the code it ran.
    """
    path = Path(run_dir) / COMMITS_FILE
    with path.open("a" if resume else "w") as f:
        f.write(git_commit() + "\n")


def run_commits(run_dir: Path) -> str:
    """The commits a run started from, in order, joined by ``+`` (today's when none noted)."""
    path = Path(run_dir) / COMMITS_FILE
    lines = path.read_text().split() if path.exists() else []
    unique = list(dict.fromkeys(lines))
    return "+".join(unique) if unique else git_commit()


def sliding_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean over the last ``window`` values (fewer at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, dtype=float), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def finish_run(run_dir: Path, cfg, frames: int, wall_s: float, collectors, envs) -> dict:
    """Write summary.json, print (and plot) the learning curve, release collectors and envs."""
    summary = {
        "episodes": cfg.collector.episodes,
        "frames": frames,
        "wall_s": wall_s,
        "commit": run_commits(run_dir),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(learning_curve_table(run_dir))
    if cfg.logger.plot:
        print(f"learning curve: {plot_learning_curve(run_dir)}")
    for collector in collectors:
        collector.shutdown()
    for env in envs:
        if env is not None:
            env.close()
    return summary


class Timer:
    def __init__(self, offset: float = 0.0):
        self.offset = offset
        self.start = time.perf_counter()

    def __call__(self) -> float:
        return self.offset + time.perf_counter() - self.start


def evaluate(
    env,
    policy,
    episodes: int,
    max_steps: int,
    video: Path | None,
    before_episode=None,
    seed: int | None = None,
    generators=(),
):
    """Mean return and success rate of ``episodes`` rollouts; the first saved to ``video``.

    ``env`` is seeded with ``seed`` first, so that an evaluation meets the same start states
    in a resumed run as in an uninterrupted one. The global generators and ``generators``
    (the policy's own) are restored afterwards: evaluating leaves the training run as it was.
    """
    saved = rng_state(), [g.get_state() for g in generators]
    try:
        if seed is not None:
            env.set_seed(seed)
        return _evaluate(env, policy, episodes, max_steps, video, before_episode)
    finally:
        set_rng_state(saved[0])
        for generator, state in zip(generators, saved[1], strict=True):
            generator.set_state(state)


def episode_seed(cfg: DictConfig, episode: int) -> int:
    """Seed of training episode ``episode``: the env is reseeded per episode so that a resumed
    run meets the same start states as an uninterrupted one."""
    return cfg.seed * 1_000_003 + episode


def eval_seed(cfg: DictConfig, episode: int) -> int:
    """Seed of the evaluation after ``episode``: apart from the training episodes' seeds."""
    return (cfg.seed + 7) * 1_000_003 + episode


def episode_bar(cfg: DictConfig, start_episode: int, desc: str):
    """The episodes from ``start_episode`` on, as a tqdm bar counting ``k/N`` of the whole run."""
    return tqdm.tqdm(
        range(start_episode, cfg.collector.episodes),
        desc=desc,
        unit="ep",
        initial=start_episode,
        total=cfg.collector.episodes,
    )


def _evaluate(env, policy, episodes: int, max_steps: int, video: Path | None, before_episode):
    returns, successes = [], []
    with torch.no_grad():
        for k in range(episodes):
            if before_episode is not None:
                before_episode()
            rollout = env.rollout(max_steps, policy)
            ep_return, success = episode_outcome(rollout)
            returns.append(ep_return)
            successes.append(success)
            if video is not None and k == 0:
                video.parent.mkdir(exist_ok=True)
                save_video(rollout["pixels"].numpy(), video)
    return round(sum(returns) / len(returns), 4), sum(successes) / len(successes)


def save_video(frames, path: Path, fps: int = 10) -> None:
    """Frames ``[T, H, W, 3]`` uint8 (RGB) to an mp4 file."""
    import cv2

    frames = np.asarray(frames)
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    try:
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
