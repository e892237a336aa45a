"""A fixed-seed run, compared with a recorded reference: does a change keep what runs compute?

Runs a method's recipe at its defaults (``--method``, :data:`CASES`: ``airl`` 8 episodes of
PushBall with dense reward; ``sac`` the same task, 14 episodes, the last 4 of them learning;
``airl-shear`` and ``sac-shear`` ScrewNut with the signed shear; ``airl-vreset`` and
``airl-shear-vreset`` those with the value refitted each episode, ``airl-shear-vreset-ends``
with the termination model too, ``airl-nopess`` and ``airl-shear-nopess`` with the terminal
value at the members' mean; seed 0, no evaluation, one
thread) in a temporary folder, reads its ``episodes.csv`` and compares every logged value of
the case's columns with the method's reference of this machine in ``benchmarks/reference/``.
Prints ONE JSON object: ``match`` (all equal), ``differences`` (the first episode and column
that differ, with both values), ``wall_s``, the commit and machine of this run and of the
reference. Exits 1 on a mismatch.

A refactor that keeps behaviour keeps every value; a change that alters what a run computes
records a new reference (``--record``), and says so in its commit. The values depend on the
machine: ``precision="auto"`` plans in bf16 where bf16 matmul is fast, fp32 elsewhere, and fp32
kernels sum in another order on another instruction set (two CPUs named ``AMD EPYC``, with and
without AVX-512, differ from the first planned episode on). So each machine (the CPU model and
the instruction set ATen dispatches to, :func:`this_machine`) has its own reference:
``<method>_fixed_seed.json``, the first recorded, and ``<method>_fixed_seed_<machine>.json``
for each further one, which ``--record`` on that machine writes. A run is compared with its
machine's, or, where there is none, one of the same CPU model that names no instruction set
(recorded before they were noted); a reference of another machine is reported as such
(``same_cpu`` false), not compared blindly.

``--mark`` adds this commit (with its machine) to the reference's ``matched`` list when the run
matches: the commits whose default path is known to compute what the reference's commit did.
``recipes/compare.py`` counts a run of the defaults as today's code where its commit's run code
and today's are linked by the references (``recipes.compare.matched_reference``).
``--checkout DIR`` runs the recipe of another checkout (a ``git worktree`` of an earlier
commit) against this checkout's reference. A checkout whose only changes are to the references
counts as clean, so one checkout marks the methods one after another.

Usage: ``python benchmarks/fixed_seed_run.py [--method METHOD]
[--record | --mark] [--checkout DIR] [--episodes N]``.
"""

# ruff: noqa: E402  (recipes.compare is imported after the repository's root is on sys.path)

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the recipes are run from the repository root, not installed

import torch

from recipes.common.run import cpu_model
from recipes.compare import FIXED_SEED_REFERENCES as REFERENCES
from recipes.compare import METHODS
from recipes.compare import fixed_seed_references as reference_paths
from recipes.compare import overrides as method_overrides

COLUMNS = (
    "return",
    "success",
    "charts/extrinsic",
    "charts/info_gain",
    "losses/val_nll",
    "losses/val_reward_mse",
)
SAC_COLUMNS = ("return", "success", "losses/actor", "losses/qvalue", "losses/alpha", "charts/alpha")
OVERRIDES = ("env.name=PushBall", "env.kwargs.reward_type=dense", "seed=0", "eval.every=0")
# ScrewNut with the gel's signed shear: the task and the method's overrides as recipes.compare
# runs them, so the reference checks the settings of the runs it vouches for.
SHEAR = ("env.name=ScrewNut", "env.kwargs.reward_type=dense", "seed=0", "eval.every=0")
# method -> (recipe, overrides, columns, default episodes). SAC's first 10 episodes are random
# (collector.init_random_episodes): 14 give 4 of gradient steps, 160 of them.


def case(method: str) -> tuple:
    """``method``'s case: its recipe (recipes.compare's), its task's base overrides (a
    ``-shear`` method's is ScrewNut's) and the method's own, as recipes.compare runs it."""
    recipe = METHODS[method][0]
    task, base = ("ScrewNut", SHEAR) if "-shear" in method else ("PushBall", OVERRIDES)
    columns, episodes = (SAC_COLUMNS, 14) if recipe == "sac" else (COLUMNS, 8)
    return recipe, (*base, *method_overrides(method, task)), columns, episodes


CASES = {
    "airl": case("airl"),
    "airl-shear": case("airl-shear"),
    # The value refitted each episode (the runs of recipes.compare's airl-vreset methods): a
    # path the defaults do not take.
    "airl-vreset": case("airl-vreset"),
    "airl-shear-vreset": case("airl-shear-vreset"),
    # And with where episodes end (world_model.termination): the seat ends ScrewNut's episodes.
    "airl-shear-vreset-ends": case("airl-shear-vreset-ends"),
    # The terminal value at the members' mean (value.pessimism=0): the bound's kappa is 0 there.
    "airl-nopess": case("airl-nopess"),
    "airl-shear-nopess": case("airl-shear-nopess"),
    "sac": case("sac"),
    "sac-shear": case("sac-shear"),
}


def this_machine() -> dict:
    """What a run's values depend on: the CPU model, and the instruction set ATen's kernels
    dispatch to (``AVX2``, ``AVX512``, ...), which two CPUs of one model name can differ in."""
    return {"cpu": cpu_model(), "isa": torch.backends.cpu.get_cpu_capability()}


def reference_for(references: list[tuple[Path, dict]], here: dict) -> tuple[Path, dict] | None:
    """The reference to compare a run on ``here`` (:func:`this_machine`) with: the one of the same
    CPU model and instruction set; else one of the same model that names no instruction set (a
    reference recorded before they were noted); else None."""
    for isa in (here["isa"], None):
        for path, ref in references:
            if ref.get("cpu") == here["cpu"] and ref.get("isa") == isa:
                return path, ref
    return None


def new_reference_path(method: str, here: dict) -> Path:
    """Where ``--record`` writes a reference of a machine the method has none of."""
    first = REFERENCES / f"{method}_fixed_seed.json"
    if not first.exists():
        return first
    slug = re.sub(r"[^a-z0-9]+", "-", f"{here['cpu']} {here['isa']}".lower()).strip("-")
    return REFERENCES / f"{method}_fixed_seed_{slug}.json"


def commit(checkout: Path = ROOT) -> str:
    """``checkout``'s commit, ``-dirty`` when its tracked files other than the references differ
    from it (a mark of one method leaves the checkout fit to mark the next)."""
    git = ["git", "-C", str(checkout)]
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0:
        return "unknown"
    status = [*git, "status", "--porcelain", "--untracked-files=no", "--"]
    changed = subprocess.run(
        [*status, ".", ":(exclude)benchmarks/reference"], capture_output=True, text=True
    ).stdout.strip()
    return head.stdout.strip() + ("-dirty" if changed else "")


def run(method: str, episodes: int, checkout: Path = ROOT) -> tuple[list[dict], float]:
    """The recipe's logged rows of ``method`` for ``episodes`` episodes, run from
    ``checkout``'s code, and its wall time."""
    recipe, overrides, columns, _ = CASES[method]
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        cmd = [
            sys.executable,
            "-m",
            f"recipes.{recipe}.train",
            *overrides,
            f"collector.episodes={episodes}",
            f"logger.run_dir={run_dir}",
            "logger.plot=false",
            "threads=1",
        ]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        start = time.perf_counter()
        done = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if done.returncode != 0:
            raise SystemExit(f"the recipe failed:\n{done.stderr[-3000:]}")
        with open(run_dir / "episodes.csv", newline="") as f:
            rows = [{k: row.get(k, "") for k in ("episode", *columns)} for row in csv.DictReader(f)]
    return rows, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", choices=list(CASES), default="airl")
    parser.add_argument("--episodes", type=int, default=None, help="default: the method's")
    parser.add_argument("--record", action="store_true", help="write the reference from this run")
    parser.add_argument(
        "--mark", action="store_true", help="on a match, add this commit to the reference's list"
    )
    parser.add_argument(
        "--checkout",
        type=Path,
        default=ROOT,
        help="run the recipe of another checkout (a git worktree of an earlier commit) against "
        "this one's reference",
    )
    args = parser.parse_args()
    if args.record and args.mark:
        parser.error("--record writes a new reference, --mark adds to one: give one of them")
    recipe, overrides, columns, default_episodes = CASES[args.method]
    if args.episodes is None:
        args.episodes = default_episodes
    if not (args.checkout / "recipes" / recipe / "train.py").is_file():
        parser.error(f"--checkout {args.checkout}: no recipes/{recipe}/train.py there")
    if args.record and args.checkout != ROOT:
        parser.error("--record writes this checkout's reference from its own code: no --checkout")
    # The commit before the run: the code it runs, whatever changes beside it meanwhile.
    here = {"commit": commit(args.checkout), **this_machine(), "episodes": args.episodes}
    if args.mark and here["commit"].endswith("-dirty"):
        parser.error(f"--mark needs a clean checkout: {here['commit']} has changes")
    references = [(p, json.loads(p.read_text())) for p in reference_paths(args.method)]
    chosen = reference_for(references, here)
    rows, wall = run(args.method, args.episodes, args.checkout)
    if args.record:
        # This machine's reference is replaced; another machine's (one that names no
        # instruction set may be another's) stays beside a new one.
        exact = chosen is not None and chosen[1].get("isa") == here["isa"]
        reference = chosen[0] if exact else new_reference_path(args.method, here)
        reference.parent.mkdir(parents=True, exist_ok=True)
        # The recording commit is the first that matches it (``--mark`` adds the others).
        matched = [] if here["commit"].endswith("-dirty") else [dict(here)]
        record = {**here, "overrides": list(overrides), "rows": rows, "matched": matched}
        reference.write_text(json.dumps(record, indent=1))
        print(json.dumps({"recorded": str(reference.relative_to(ROOT)), **here, "wall_s": wall}))
        return
    if not references:
        raise SystemExit(f"no reference of {args.method} in {REFERENCES}: record one with --record")
    # No reference of this machine: compared with the first, reported as of another machine.
    reference, ref = chosen or references[0]
    expected = ref["rows"][: args.episodes]
    differences = [
        {"episode": i, "column": k, "reference": r[k], "now": n[k]}
        for i, (r, n) in enumerate(zip(expected, rows, strict=False))
        for k in columns
        if r[k] != n[k]
    ]
    if len(expected) < len(rows):
        differences.append({"episode": len(expected), "column": "reference has fewer episodes"})
    result = {
        "match": not differences,
        "same_cpu": chosen is not None,
        "differences": differences[:5],
        "returns": [float(r["return"]) for r in rows],
        "wall_s": wall,
        **here,
        "reference": {
            "file": str(reference.relative_to(ROOT)),
            "commit": ref["commit"],
            "cpu": ref["cpu"],
            "isa": ref.get("isa"),
        },
    }
    if args.mark and not differences and result["same_cpu"]:
        matched = [m for m in ref.get("matched", []) if m["commit"] != here["commit"]]
        ref["matched"] = [*matched, {k: here[k] for k in ("commit", "cpu", "isa")}]
        reference.write_text(json.dumps(ref, indent=1))
        result["marked"] = str(reference.relative_to(ROOT))
    print(json.dumps(result))
    if differences:
        sys.exit(1)


if __name__ == "__main__":
    main()
