"""The run folder: its lock, checkpoints, resume, the commits and machines it ran on, and its
end.

A run folder (``logger.run_dir``) holds one run. :func:`open_run` locks it for the process
(:class:`RunLock`), refuses to start it over, and resumes it only with the settings it ran with
(apart from :data:`RESUMABLE_CHANGES`). A checkpoint holds tensors and plain containers only and
is read with ``torch.load(weights_only=True)``; its replay buffer goes through TorchRL's
``ReplayBuffer.dumps`` / ``loads``, and a buffer folder holding a pickle of anything but plain
data is refused: a checkpoint from elsewhere cannot run code.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pickle
import platform
import shutil
import subprocess
import warnings
from pathlib import Path

import torch
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

from recipes.common.plots import learning_curve_table, plot_learning_curve

LOCK_FILE = "run.lock"
COMMITS_FILE = "commits.txt"
MACHINES_FILE = "machines.txt"  # a line per start, as COMMITS_FILE
CHECKPOINT_FILE = "checkpoint.pt"
# What Hydra writes into a run folder before the recipe starts (hydra.run.dir), and the lock.
NOT_A_RUN = ("hydra", LOCK_FILE)
# Settings a resumed run may change: how long it runs and how it reports, not what it learns.
# (``tag`` only names the run folder.)
RESUMABLE_CHANGES = (
    "resume",
    "threads",
    "tag",
    "collector.episodes",
    "logger.",
    "eval.",
    "checkpoint.",
)
# Settings added to the recipes after runs were made, each with the value that computes what the
# code before it did: a saved config that lacks one is read as holding that value.
ADDED_AS_BEFORE = {
    "value.reset_each_episode": False,
    "world_model.termination": False,
    "planner.info_gain_after_end": "drop",
    "value.pessimism_over": "value",
    "value.features": "dims",
}
# Files of a pickle, which TorchRL's buffer loads would unpickle.
PICKLE_SUFFIXES = (".pkl", ".pickle")


def run_folder(cfg: DictConfig) -> Path:
    """``logger.run_dir`` as an absolute path (relative to where the recipe was started)."""
    return Path(to_absolute_path(cfg.logger.run_dir))


class RunLock:
    """An exclusive lock on a run folder, held until :meth:`release` or the process ends.

    ``fcntl.flock`` on ``run.lock``, which records the holder's PID; a second holder, in
    another process or the same one, is refused naming it. The kernel releases the lock of a
    killed process, so a killed run can be resumed at once.
    """

    def __init__(self, run_dir: Path):
        run_dir.mkdir(parents=True, exist_ok=True)
        self.path = run_dir / LOCK_FILE
        self.file = self.path.open("a+")
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.seek(0)
            holder = self.file.read().strip() or "unknown"
            self.file.close()
            raise SystemExit(
                f"{run_dir} is in use by process {holder}, which holds {self.path}: wait for it "
                "to end, or choose another logger.run_dir"
            ) from None
        self.file.seek(0)
        self.file.truncate()
        self.file.write(f"{os.getpid()}\n")
        self.file.flush()

    def release(self) -> None:
        if not self.file.closed:
            fcntl.flock(self.file, fcntl.LOCK_UN)
            self.file.close()


def holds_a_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds anything but Hydra's output and the lock."""
    return run_dir.is_dir() and any(p.name not in NOT_A_RUN for p in run_dir.iterdir())


@contextlib.contextmanager
def refusals_leave_no_folder(run_dir: Path):
    """On a refusal (``SystemExit``) inside, remove ``run_dir`` if it holds no run.

    Hydra creates the folder (its ``hydra/`` output) before the recipe reads its config; a
    config refused then leaves nothing behind. A folder that holds a run is left as it is.
    """
    try:
        yield
    except SystemExit:
        if run_dir.is_dir() and not holds_a_run(run_dir):
            shutil.rmtree(run_dir, ignore_errors=True)
        raise


def open_run(cfg: DictConfig, run_dir: Path, buffer) -> tuple[RunLock, dict | None]:
    """Lock the run folder and read its checkpoint (``None``: start at episode 0).

    A folder that already holds a run is never started over (that would delete its
    checkpoint and replay buffer): without ``resume=true`` it is refused. A resumed run must
    have the settings it was started with, apart from ``RESUMABLE_CHANGES``.
    """
    lock = RunLock(run_dir)
    try:
        state = _resume(cfg, run_dir, buffer)
    except SystemExit:
        lock.release()
        raise
    return lock, state


def _resume(cfg: DictConfig, run_dir: Path, buffer) -> dict | None:
    held = [name for name in (CHECKPOINT_FILE, "episodes.csv") if (run_dir / name).exists()]
    if held and not cfg.resume:
        raise SystemExit(
            f"{run_dir} already holds a run ({', '.join(held)}): resume=true continues it; to "
            "start over, remove the folder or choose another logger.run_dir"
        )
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
                stacklevel=3,
            )
    if state is not None:
        print(f"resuming {run_dir} at episode {state['episode']}")
    elif cfg.resume:
        print(f"no checkpoint in {run_dir}: starting at episode 0")
    return state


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
    os.replace(tmp, run_dir / CHECKPOINT_FILE)
    for old in run_dir.glob("buffer_*"):
        if old.name != buffer_dir:
            shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(run_dir: Path, buffer) -> dict | None:
    """The last checkpoint of ``run_dir`` (its buffer loaded into ``buffer``), or None.

    Tensors and plain containers only (``weights_only=True``); a buffer folder outside the run
    folder, or holding a pickled object (:func:`plain_pickle`), is refused.
    """
    path = run_dir / CHECKPOINT_FILE
    if not path.exists():
        return None
    state = torch.load(path, weights_only=True)
    buffer_dir = (run_dir / state["buffer_dir"]).resolve()
    if buffer_dir.parent != run_dir.resolve():
        raise SystemExit(f"{path} names a buffer outside its run folder: {state['buffer_dir']!r}")
    unsafe = [
        p for p in buffer_dir.rglob("*") if p.suffix in PICKLE_SUFFIXES and not plain_pickle(p)
    ]
    if unsafe:
        raise SystemExit(
            f"{buffer_dir} holds pickled objects, which loading would run as code: "
            + ", ".join(str(p.relative_to(buffer_dir)) for p in unsafe)
        )
    buffer.loads(buffer_dir)
    return state


class _NoGlobals(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        raise pickle.UnpicklingError(f"names {module}.{name}")


def plain_pickle(path: Path) -> bool:
    """Whether the pickle at ``path`` holds plain data only (no class or function, which is
    what unpickling could run): TorchRL's ``dumps`` writes one, ``prefetch.pkl``, of ints and
    an empty tuple for a buffer that does not prefetch."""
    try:
        with path.open("rb") as f:
            _NoGlobals(f).load()
    except (pickle.UnpicklingError, EOFError, ValueError):
        return False
    return True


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
    ``key = now`` settings its saved config lacks (added to the recipe since it started), but
    for those of :data:`ADDED_AS_BEFORE` at the value the code before them computed."""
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
        and not (key in ADDED_AS_BEFORE and new[key] == ADDED_AS_BEFORE[key])
    ]
    return changes, added


def git_commit() -> str:
    """The repository's commit, ``-dirty`` when tracked files differ from it."""
    try:
        root = Path(__file__).resolve().parents[2]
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


def cpu_model() -> str:
    """The CPU model as ``lscpu`` names it (``platform.processor()`` where it is missing)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor()
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def machine() -> str:
    """This machine as a run records it: the CPU model and the CPUs the process may use."""
    # The CPUs this process may run on (a container's or taskset's share), where the OS says.
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cpu_model()} ({platform.machine()}, {cpus} CPUs)"


def record_start(run_dir: Path, resume: bool) -> None:
    """Note the code a run (or its resumed part) starts with and the machine it starts on: one
    line per start in :data:`COMMITS_FILE` and :data:`MACHINES_FILE`.

    The summary's ``commit`` and ``machine`` are read from here at the end, so that a run during
    which the repository moved on still names the code it ran, and a run resumed elsewhere
    names both machines.
    """
    for name, value in ((COMMITS_FILE, git_commit()), (MACHINES_FILE, machine())):
        with (Path(run_dir) / name).open("a" if resume else "w") as f:
            f.write(value + "\n")


def noted_starts(run_dir: Path, name: str) -> str | None:
    """The distinct lines of a start record (:data:`COMMITS_FILE`, :data:`MACHINES_FILE`) in
    order, joined by ``+``; None where the run folder has none."""
    path = Path(run_dir) / name
    if not path.exists():
        return None
    unique = list(dict.fromkeys(line for line in path.read_text().splitlines() if line))
    return "+".join(unique) or None


def run_commits(run_dir: Path) -> str:
    """The commits a run started from, in order, joined by ``+`` (today's when none noted)."""
    return noted_starts(run_dir, COMMITS_FILE) or git_commit()


def finish_run(
    run_dir: Path, cfg, frames: int, wall_s: float, random_episodes: int, collectors, envs
) -> dict:
    """Write summary.json, print (and plot) the learning curve, release collectors and envs.

    ``random_episodes``: the first episodes, which act at random (marked on the plot).
    """
    summary = {
        "episodes": cfg.collector.episodes,
        "frames": frames,
        "wall_s": wall_s,
        "commit": run_commits(run_dir),
        "machine": noted_starts(run_dir, MACHINES_FILE) or machine(),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(learning_curve_table(run_dir))
    if cfg.logger.plot:
        print(f"learning curve: {plot_learning_curve(run_dir, random_episodes)}")
    for collector in collectors:
        collector.shutdown()
    for env in envs:
        if env is not None:
            env.close()
    return summary
