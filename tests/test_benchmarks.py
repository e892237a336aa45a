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

    fixed_seed_run = import_fixed_seed_run()
    from recipes.compare import FIXED_SEED_METHODS, overrides

    for method in FIXED_SEED_METHODS:
        assert method in fixed_seed_run.CASES, method
        _, case_overrides, _, _ = fixed_seed_run.CASES[method]
        task = "ScrewNut" if "env.name=ScrewNut" in case_overrides else "PushBall"
        assert set(overrides(method, task)) <= set(case_overrides), method
        references = [json.loads(p.read_text()) for p in fixed_seed_run.reference_paths(method)]
        assert any(r["matched"] for r in references), f"{method}: no commit matched a reference"


def import_fixed_seed_run():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import fixed_seed_run
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return fixed_seed_run


def test_a_run_is_compared_with_the_reference_of_its_machine():
    fsr = import_fixed_seed_run()
    avx2, avx512 = Path("airl_fixed_seed.json"), Path("airl_fixed_seed_amd-epyc-avx512.json")
    older = Path("airl_fixed_seed_old.json")  # recorded before the instruction set was noted
    refs = [
        (avx2, {"cpu": "AMD EPYC", "isa": "AVX2"}),
        (avx512, {"cpu": "AMD EPYC", "isa": "AVX512"}),
    ]
    here = {"cpu": "AMD EPYC", "isa": "AVX512"}
    assert fsr.reference_for(refs, here)[0] == avx512
    assert fsr.reference_for(refs, {**here, "isa": "AVX2"})[0] == avx2
    # A third instruction set of the model: none of its own, and the two are not it.
    assert fsr.reference_for(refs, {**here, "isa": "DEFAULT"}) is None
    assert (
        fsr.reference_for([*refs, (older, {"cpu": "AMD EPYC"})], {**here, "isa": "DEFAULT"})[0]
        == older
    )
    assert fsr.reference_for(refs, {"cpu": "Intel Xeon", "isa": "AVX512"}) is None
    # A new machine's reference goes beside the first, named by the machine.
    name = fsr.new_reference_path("airl", here).name
    assert name == "airl_fixed_seed_amd-epyc-avx512.json"
    assert fsr.this_machine()["isa"] and fsr.this_machine()["cpu"]


def test_a_checkout_whose_only_changes_are_references_is_clean(tmp_path):
    fsr = import_fixed_seed_run()

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "benchmarks" / "reference").mkdir(parents=True)
    (tmp_path / "benchmarks" / "reference" / "airl_fixed_seed.json").write_text("{}")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    assert not fsr.commit(tmp_path).endswith("-dirty")
    (tmp_path / "benchmarks" / "reference" / "airl_fixed_seed.json").write_text('{"a": 1}')
    assert not fsr.commit(tmp_path).endswith("-dirty")  # a mark of the previous method
    (tmp_path / "code.py").write_text("x = 2\n")
    assert fsr.commit(tmp_path).endswith("-dirty")
