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
