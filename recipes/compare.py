"""The paper's comparison: seeds x methods x tasks x reward types, run or collected, then reported.

    # run what is missing (resuming killed runs), two at a time, then report
    python recipes/compare.py --run --jobs 2 --tasks PushBall --reward-types dense sparse \
        --methods airl sac --seeds 0 1 2
    # only collect finished runs under runs/ and rewrite docs/results.{md,json} and the plots
    python recipes/compare.py --tasks PushBall --reward-types dense sparse --methods airl sac

Methods: ``airl`` (the recipe's defaults), ``airl-noig`` (expl_scale 0: no information gain),
``airl-notactile`` (state only), ``airl-s5`` (session 5's defaults: plain CEM, one-step
model loss), ``airl-value`` (with a terminal value), ``sac`` (TorchRL's
SAC), ``airl-shear`` and ``sac-shear`` (ScrewNut with the gel's signed shear). Success is the
object in the goal region at the episode's end; curves are smoothed over a sliding window of 10
episodes as in the paper; ``episodes_to_80`` is the number of episodes
until the 10-episode success rate first reaches 80 % (null where it never does). Entries of an
existing ``results.json`` that this call does not find runs for (outside its grid, or whose
runs are on another machine) are kept as they were, with their curves where it holds them, a
method's seeds all kept or all replaced; ``--no-keep`` drops them. Figures: per task and
reward type, ``results_<task>_<reward>.png`` compares the learners (``HEADLINE``: AIRL and
SAC with their defaults), ``results_<task>_<reward>_all.png`` has every method reported.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import git_commit, sliding_mean  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
WINDOW = 10  # paper: sliding window of 10 episodes
SUCCESS_LEVEL = 0.8
SPARSE_LEVEL = 0.6  # issue 5's bar for PushBall with sparse reward

# method -> (recipe, hydra overrides, run-folder tag)
# Session 9 made the mirrored transitions a default (world_model.reflect.probability=0.5). The
# variants run before it keep session 6's defaults, and say so with NO_REFLECTION, so that their
# commands still reproduce their runs; the two ablations were rerun with the current defaults in
# session 10 (their session-6 runs are the "-s6" methods).
NO_REFLECTION = "world_model.reflect.probability=0"
NO_IG = "planner.expl_scale=0"
NO_TACTILE = ["env.tactile_features=[]", "planner.info_gain_dims=[6,7,8,9,10,11]"]
METHODS = {
    "airl": ("airl", [], ""),
    # The defaults of sessions 6 to 8: the world model fitted on the transitions as they are.
    "airl-s6": ("airl", [NO_REFLECTION], "-s6"),
    # The ablations: no information gain (extrinsic value only); no tactile features (without
    # them the relative position moves to indices 10-11).
    "airl-noig": ("airl", [NO_IG], "-noig"),
    "airl-notactile": ("airl", NO_TACTILE, "-notactile"),
    "airl-noig-s6": ("airl", [NO_REFLECTION, NO_IG], "-noig-s6"),
    "airl-notactile-s6": ("airl", [NO_REFLECTION, *NO_TACTILE], "-notactile-s6"),
    # The defaults of session 5: plain CEM (i.i.d. candidate steps) and a one-step model loss.
    "airl-s5": (
        "airl",
        [
            NO_REFLECTION,
            "planner.noise_beta=0",
            "world_model.rollout_steps=1",
            "world_model.max_steps=300",
        ],
        "-s5",
    ),
    # The touch pooled over the repeated steps (the deepest indentation of each decision's steps).
    "airl-pool": ("airl", [NO_REFLECTION, "env.tactile_pool=max"], "-pool"),
    # Pooled touch, with the information gain over the object and the object-minus-tool features
    # only (not the touch, indices 10-12): pooled touch varies more and drew the sparse planner
    # to touching for its own sake (results_discussion.md, session 7).
    "airl-pool-objig": (
        "airl",
        [NO_REFLECTION, "env.tactile_pool=max", "planner.info_gain_dims=[6,7,8,9,13,14]"],
        "-pool-objig",
    ),
    # Members that do not read absolute positions (pad and object plane x, y; indices 0, 1, 6,
    # 7): a push learnt near the centre then holds at the sides (session 2's try predates the
    # fixes of sessions 5 and 6).
    "airl-transinv": (
        "airl",
        [NO_REFLECTION, "world_model.input_dims=[2,3,4,5,8,9,10,11,12,13,14]"],
        "-transinv",
    ),
    # The terminal value V(o_H) in the planner's extrinsic term (torchrl_airl.value).
    "airl-value": ("airl", [NO_REFLECTION, "value.enabled=true"], "-value"),
    "sac": ("sac", [], ""),
    # ScrewNut with the gel's signed shear (torchrl_airl.tactile.SHEAR_FEATURES) added to the
    # paper's features, for both learners: the entropies alone cannot tell the tool running
    # ahead of the nut from behind it (TASK_OVERRIDES holds the feature list).
    "airl-shear": ("airl", [], "-shear"),
    "sac-shear": ("sac", [], "-shear"),
}
# The paper's comparison, the first figure of each task: both learners with their current
# defaults, on ScrewNut also with the signed shear.
HEADLINE = ("airl", "sac", "airl-shear", "sac-shear")
# Methods defined for some tasks only: the shear methods for the task that has a shear to read;
# those whose overrides name PushBall's observation indices (PushBox's come one later, after
# the box's yaw; ScrewNut's state is another) for PushBall. Elsewhere a task's own overrides,
# which come after a method's, would also undo them (a test checks that none does).
TASKS = ("PushBall", "PushBox", "ScrewNut")
PUSHBALL_ONLY = ("PushBall",)
METHOD_TASKS = {
    "airl-shear": ("ScrewNut",),
    "sac-shear": ("ScrewNut",),
    "airl-notactile": PUSHBALL_ONLY,
    "airl-notactile-s6": PUSHBALL_ONLY,
    "airl-pool-objig": PUSHBALL_ONLY,
    "airl-transinv": PUSHBALL_ONLY,
}


def defined_for(method: str, task: str) -> bool:
    return task in METHOD_TASKS.get(method, (task,))


SCREW_SHEAR_FEATURES = "env.tactile_features=[mu_x,mu_y,sigma,h_x,h_y,shear_y]"
_SCALAR = r"(?:-?[\d.e+-]+|null|true|false)"
# json.dumps(indent=2) opens every non-empty list with a newline, which no string holds.
NUMBER_LIST = re.compile(rf"\[\n\s*({_SCALAR}(?:,\n\s*{_SCALAR})*)\n\s*\]")
# Per-seed lists of results.json that a table row is made from (a kept entry's row too).
ROW_KEYS = (
    "episodes_to_80",
    "wall_to_80_s",
    "episodes_to_60",
    "final_success",
    "best_success",
    "successes",
    "final_return",
    "episodes",
    "wall_s",
    "finished",
    "commit",
)
# Task-specific overrides of the recipes' PushBall defaults. PushBox's state has the box's yaw
# at index 10, so its tactile features and relative position come one index later. The screwing
# task reads shear, so it adds the flow entropies, and its state (descent, rotation) has no
# object-tool pair.
# task -> {"env": for both recipes, "airl": for the AIRL recipe only, a method: for it only}
TASK_OVERRIDES = {
    "PushBox": {
        "env": [],
        "airl": ["planner.info_gain_dims=[6,7,8,9,10,11,12,13,14,15]"],
        "airl-value": ["value.input_dims=[6,7,14,15]"],
    },
    "ScrewNut": {
        "env": ["env.tactile_features=[mu_x,mu_y,sigma,h_x,h_y]", "env.relative_position=null"],
        "airl": ["world_model.reward_input_dims=null", "planner.info_gain_dims=null"],
        "airl-value": ["value.input_dims=null"],
        "airl-shear": [SCREW_SHEAR_FEATURES],
        "sac-shear": [SCREW_SHEAR_FEATURES],
    },
}


def run_dir(runs: Path, method: str, task: str, reward_type: str, seed: int) -> Path:
    recipe, _, tag = METHODS[method]
    return runs / recipe / f"{task}-{reward_type}{tag}" / f"seed{seed}"


def command(method, task, reward_type, seed, episodes, runs: Path, extra) -> list[str]:
    recipe, overrides, _ = METHODS[method]
    if not defined_for(method, task):
        raise ValueError(
            f"method {method!r} is defined for {METHOD_TASKS[method]} only, not {task}"
        )
    out = run_dir(runs, method, task, reward_type, seed)
    return [
        sys.executable,
        str(ROOT / "recipes" / recipe / "train.py"),
        f"env.name={task}",
        f"env.kwargs.reward_type={reward_type}",
        f"seed={seed}",
        f"collector.episodes={episodes}",
        f"logger.run_dir={out}",
        "resume=true",
        *overrides,
        *TASK_OVERRIDES.get(task, {}).get("env", []),
        *(TASK_OVERRIDES.get(task, {}).get("airl", []) if recipe == "airl" else []),
        *(TASK_OVERRIDES.get(task, {}).get(method, []) if method != recipe else []),
        *extra,
    ]


def read_run(path: Path) -> dict | None:
    csv_path = path / "episodes.csv"
    if not csv_path.exists():
        return None
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    success = np.array([float(r["success"]) for r in rows])
    returns = np.array([float(r["return"]) for r in rows])
    rate = sliding_mean(success, WINDOW)

    def first_at(level: float) -> int | None:
        """Episodes until the first full window at ``level`` (None where never)."""
        hits = [i + 1 for i in range(WINDOW - 1, len(rate)) if rate[i] >= level]
        return hits[0] if hits else None

    reached = first_at(SUCCESS_LEVEL)
    summary = (
        json.loads((path / "summary.json").read_text()) if (path / "summary.json").exists() else {}
    )
    config = (
        yaml.safe_load((path / "config.yaml").read_text())
        if (path / "config.yaml").exists()
        else {}
    )
    return {
        "returns": returns,
        "success": success,
        "episodes_to_80": reached,
        "episodes_to_60": first_at(SPARSE_LEVEL),
        # Wall time (resumes included) at the end of that episode: the "80 % in 10 minutes" aim.
        "wall_to_80_s": float(rows[reached - 1]["wall_s"]) if reached else None,
        "final_success": float(success[-WINDOW:].mean()),
        "best_success": float(rate[WINDOW - 1 :].max()) if len(rate) >= WINDOW else None,
        "successes": int(success.sum()),
        "final_return": float(returns[-WINDOW:].mean()),
        "episodes": len(rows),
        "wall_s": float(rows[-1]["wall_s"]),
        "finished": bool(summary),
        "commit": summary.get("commit"),
        "config": config,
    }


def per_seed(infos: list[dict], key: str, fmt: str = "{}", scale: float | None = None) -> str:
    def cell(value):
        return fmt.format(value if scale is None else value * scale)

    return ", ".join("-" if i[key] is None else cell(i[key]) for i in infos)


def plot(task: str, reward_type: str, curves: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for method, runs in curves.items():
        length = min(len(r["returns"]) for r in runs)
        for ax, key in ((ax1, "returns"), (ax2, "success")):
            smooth = np.stack([sliding_mean(r[key][:length], WINDOW) for r in runs])
            x = np.arange(1, length + 1)
            mean, std = smooth.mean(0), smooth.std(0)
            ax.plot(x, mean, label=f"{method} ({len(runs)} seeds)")
            ax.fill_between(x, mean - std, mean + std, alpha=0.2)
    ax1.set_ylabel(f"episode return ({WINDOW}-episode mean)")
    ax2.set_ylabel(f"success rate ({WINDOW}-episode window)")
    ax2.set_ylim(-0.05, 1.05)
    for ax in (ax1, ax2):
        ax.set_xlabel("episode")
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"{task}, {reward_type} reward: mean and std over seeds")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["PushBall"], choices=TASKS)
    parser.add_argument("--reward-types", nargs="+", default=["dense", "sparse"])
    parser.add_argument("--methods", nargs="+", default=["airl", "sac"], choices=list(METHODS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--episodes-airl", type=int, default=100)
    parser.add_argument("--episodes-sac", type=int, default=1000)
    parser.add_argument("--run", action="store_true", help="run (or resume) the missing runs first")
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side, one thread each")
    parser.add_argument("--runs", type=Path, default=ROOT / "runs")
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    parser.add_argument("--extra", nargs="*", default=[], help="hydra overrides for every run")
    parser.add_argument(
        "--keep",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep results.json entries whose runs are not under --runs",
    )
    args = parser.parse_args()

    grid = [
        (m, t, r, s)
        for t in args.tasks
        for r in args.reward_types
        for m in args.methods
        for s in args.seeds
        if defined_for(m, t)
    ]
    commands = {}
    for m, t, r, s in grid:
        episodes = args.episodes_sac if METHODS[m][0] == "sac" else args.episodes_airl
        commands[(m, t, r, s)] = command(m, t, r, s, episodes, args.runs, args.extra)
    if args.run:
        env = {**os.environ, "OMP_NUM_THREADS": "1"}

        def launch(key):
            info = read_run(run_dir(args.runs, *key))
            if info is not None and info["finished"]:
                return
            log = run_dir(args.runs, *key).parent / f"{run_dir(args.runs, *key).name}.log"
            log.parent.mkdir(parents=True, exist_ok=True)
            with log.open("a") as f:
                subprocess.run(
                    commands[key], env=env, stdout=f, stderr=subprocess.STDOUT, check=False
                )

        with ThreadPoolExecutor(args.jobs) as pool:
            list(pool.map(launch, grid))

    results: dict = {}
    previous = {}
    if args.keep and (args.docs / "results.json").exists():
        previous = json.loads((args.docs / "results.json").read_text())["results"]
    (args.docs / "img").mkdir(parents=True, exist_ok=True)
    lines = [
        "# Results",
        "",
        f"Generated by `recipes/compare.py` at commit {git_commit()} on "
        f"{platform.machine()} ({os.cpu_count()} cores), one torch thread per run;",
        "the commit each run started from is listed per run in results.json (for runs that",
        "ended before commit d2b9727: the one checked out when they ended).",
        "Success: the object in the goal region at the episode's end. `episodes to 80%`: episodes",
        f"until the {WINDOW}-episode success rate first reaches 80% (- where it never does);",
        "`min to 80%`: the run's wall time until then (runs shared the 2 cores, two to five",
        "at a time: results_discussion.md says which);",
        "`episodes to 60%`: as `episodes to 80%` at 60% (the bar for sparse reward).",
        "The one-seed runs that set the AIRL defaults: [tuning.md](tuning.md).",
        "",
    ]
    if (args.docs / "results_discussion.md").exists():
        lines += ["What these runs show, and what they do not: "]
        lines += ["[results_discussion.md](results_discussion.md).", ""]
    # This call's grid, plus whatever the previous report holds beyond it (kept as it was).
    # The previous report's order first, so that adding to it leaves its layout as it was.
    for t in dict.fromkeys([*previous, *args.tasks]):
        for r in dict.fromkeys([*previous.get(t, {}), *args.reward_types]):
            before = previous.get(t, {}).get(r, {})
            methods = [m for m in METHODS if m in args.methods or m in before]
            methods += [m for m in before if m not in METHODS]
            curves = {}
            found = {}  # method -> [(seed, run)], the methods with at least one run
            kept = {}  # method -> its previous results.json entry, runs not here
            for m in methods:
                runs = []
                if m in args.methods and t in args.tasks and r in args.reward_types:
                    runs = [(s, read_run(run_dir(args.runs, m, t, r, s))) for s in args.seeds]
                    runs = [(s, info) for s, info in runs if info is not None]
                if runs:
                    found[m] = runs
                elif m in before:
                    kept[m] = before[m]
            for m, entry in kept.items():
                n = len(entry["seeds"])
                infos = [{k: entry.get(k, [None] * n)[i] for k in ROW_KEYS} for i in range(n)]
                for info, curve in zip(
                    infos, entry.get("curves", [None] * len(infos)), strict=True
                ):
                    if curve is not None:
                        info["returns"] = np.array(curve["return"], dtype=float)
                        info["success"] = np.array(curve["success"], dtype=float)
                    info["config"] = entry["config"]
                found[m] = list(zip(entry["seeds"], infos, strict=True))
            found = {m: found[m] for m in methods if m in found}
            if not found:
                continue  # nothing run for this task and reward type
            lines += [f"## {t}, {r} reward", ""]
            lines += [
                "| method | seeds | episodes | episodes to 80% | min to 80% | episodes to 60% "
                "| successes | best 10-ep rate | final success | final return | wall time (min) |"
            ]
            lines += ["|---|---|---|---|---|---|---|---|---|---|---|"]
            for m, runs in found.items():
                infos = [info for _, info in runs]
                if all("returns" in i for i in infos):
                    curves[m] = infos
                entry = {"seeds": [s for s, _ in runs]}
                entry.update({k: [i[k] for i in infos] for k in ROW_KEYS})
                entry["config"] = infos[0]["config"]
                if m in kept:
                    entry["command"] = kept[m]["command"]
                else:
                    # The episodes the runs have, which can differ from this call's budget.
                    entry["command"] = " ".join(
                        "python" if c == sys.executable else str(c).replace(f"{ROOT}/", "")
                        for c in command(
                            m, t, r, runs[0][0], infos[0]["episodes"], args.runs, args.extra
                        )
                    )
                if m in curves:  # per episode, so a later report can plot runs it lacks
                    entry["curves"] = [
                        {
                            "return": [round(float(x), 4) for x in i["returns"]],
                            "success": [int(x) for x in i["success"]],
                        }
                        for i in infos
                    ]
                results.setdefault(t, {}).setdefault(r, {})[m] = entry
                final = np.mean([i["final_success"] for i in infos])
                final_ret = np.mean([i["final_return"] for i in infos])
                wall = np.mean([i["wall_s"] for i in infos]) / 60
                cells = [m, str(len(infos)), per_seed(infos, "episodes")]
                cells += [per_seed(infos, "episodes_to_80")]
                cells += [per_seed(infos, "wall_to_80_s", "{:.1f}", scale=1 / 60)]
                cells += [per_seed(infos, "episodes_to_60"), per_seed(infos, "successes")]
                cells += [per_seed(infos, "best_success", "{:.1f}"), f"{final:.2f}"]
                cells += [f"{final_ret:.1f}", f"{wall:.1f}"]
                lines.append("| " + " | ".join(cells) + " |")
            name, caption = f"results_{t}_{r}.png", f"{t} {r}"
            headline = {m: c for m, c in curves.items() if m in HEADLINE}
            if len(curves) < len(found) and (args.docs / "img" / name).exists():
                # Kept entries without curves: their earlier plot stays, beside a new one.
                lines += ["", f"![{t} {r}](img/{name})"]
                name = f"results_{t}_{r}_{'_'.join(curves)}.png"
            elif headline and len(headline) < len(curves):
                # The comparison alone first, then every method (ten curves hide the two).
                plot(t, r, headline, args.docs / "img" / name)
                lines += ["", f"![{t} {r}](img/{name})"]
                name, caption = f"results_{t}_{r}_all.png", f"{t} {r}, every method"
            if curves:
                plot(t, r, curves, args.docs / "img" / name)
                lines += ["", f"![{caption}](img/{name})"]
            lines.append("")
            for m in found:
                lines += [f"- `{m}` (seed 0; the others change `seed=`): "]
                lines += [f"  `{results[t][r][m]['command']}`"]
            lines.append("")
    text = json.dumps({"results": results}, indent=2)
    # Lists of numbers on one line each: the per-episode curves would otherwise take a line
    # per episode.
    text = NUMBER_LIST.sub(lambda m: "[" + re.sub(r",\s*", ", ", m.group(1)) + "]", text)
    (args.docs / "results.json").write_text(text)
    (args.docs / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.docs / 'results.md'} and {args.docs / 'results.json'}")


if __name__ == "__main__":
    main()
