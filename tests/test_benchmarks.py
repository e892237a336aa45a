"""benchmarks/fixed_seed_run.py: what it refuses before it runs anything (the run itself is
minutes long and belongs to the benchmark, not to the tests)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def fixed_seed_run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "fixed_seed_run.py"), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--record", "--mark"], "give one of them"),
        (["--checkout", "."], "no recipes/airl/train.py there"),
        (["--record", "--checkout", "other"], "no --checkout"),
        (["--method", "sac", "--checkout", "other"], "no recipes/sac/train.py there"),
        (["--method", "ppo"], "invalid choice: 'ppo'"),
    ],
)
def test_contradicting_or_missing_arguments_are_refused_before_the_run(args, message, tmp_path):
    other = tmp_path / "other"  # looks like a checkout of the project
    (other / "recipes" / "airl").mkdir(parents=True)
    (other / "recipes" / "airl" / "train.py").write_text("")
    args = [{".": str(tmp_path), "other": str(other)}.get(a, a) for a in args]
    done = fixed_seed_run(*args)
    assert done.returncode == 2 and message in done.stderr


def test_every_method_compare_vouches_for_by_a_reference_has_its_case_and_reference():
    """recipes.compare counts runs of FIXED_SEED_METHODS as today's by their references: each
    needs a case that runs the method's overrides and a reference some commit matched."""
    import json

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import fixed_seed_run
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    from recipes.compare import FIXED_SEED_METHODS, overrides

    for method in FIXED_SEED_METHODS:
        assert method in fixed_seed_run.CASES, method
        _, case_overrides, _, _ = fixed_seed_run.CASES[method]
        task = "ScrewNut" if "env.name=ScrewNut" in case_overrides else "PushBall"
        assert set(overrides(method, task)) <= set(case_overrides), method
        reference = json.loads(fixed_seed_run.reference_path(method).read_text())
        assert reference["matched"], f"{method}: no commit matched its reference"
