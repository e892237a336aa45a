"""recipes/compare.py reads runs and reports episodes to 80 % success as the paper counts them."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
import compare  # noqa: E402


def write_run(path: Path, successes: list[int]) -> None:
    path.mkdir(parents=True)
    with (path / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["episode", "return", "success", "wall_s"])
        writer.writeheader()
        for i, s in enumerate(successes):
            writer.writerow({"episode": i, "return": 10.0 * s - 5, "success": s, "wall_s": i})
    (path / "summary.json").write_text(json.dumps({"commit": "abc"}))
    (path / "config.yaml").write_text("seed: 0\n")


def test_episodes_to_80_is_the_first_full_window_at_80_percent(tmp_path):
    # Window of 10: episodes 3-12 hold 8 successes, the first window that does.
    successes = [0, 0, 0] + [1, 1, 1, 1, 0, 1, 1, 0, 1, 1] + [0] * 7
    write_run(tmp_path / "run", successes)
    info = compare.read_run(tmp_path / "run")
    assert info["episodes_to_80"] == 13
    assert info["wall_to_80_s"] == 12  # the wall clock at the end of episode 13 (index 12)
    assert info["episodes_to_60"] == 10  # episodes 0-9 already hold 6
    assert info["successes"] == sum(successes)
    assert info["final_success"] == 0.2 and info["best_success"] == 0.8


def test_a_run_that_never_gets_there_reports_null(tmp_path):
    write_run(tmp_path / "run", [1, 0] * 10)
    info = compare.read_run(tmp_path / "run")
    assert info["episodes_to_80"] is None and info["wall_to_80_s"] is None


def test_report_nests_results_by_task_reward_and_method(tmp_path):
    runs, docs = tmp_path / "runs", tmp_path / "docs"
    for seed in (0, 1):
        write_run(compare.run_dir(runs, "airl", "PushBall", "dense", seed), [1] * 12)
    cmd = [sys.executable, str(ROOT / "recipes" / "compare.py"), "--runs", str(runs)]
    cmd += ["--docs", str(docs), "--reward-types", "dense", "--methods", "airl", "sac"]
    cmd += ["--seeds", "0", "1"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    results = json.loads((docs / "results.json").read_text())["results"]
    airl = results["PushBall"]["dense"]["airl"]
    assert airl["episodes_to_80"] == [10, 10] and airl["seeds"] == [0, 1]
    assert "sac" not in results["PushBall"]["dense"]  # no run, no entry
    assert (docs / "img" / "results_PushBall_dense.png").exists()
    assert "| airl | 2 |" in (docs / "results.md").read_text()


def test_the_first_figure_compares_the_learners_and_the_second_has_every_method(tmp_path):
    runs, docs = tmp_path / "runs", tmp_path / "docs"
    for method in ("airl", "airl-noig", "sac"):
        write_run(compare.run_dir(runs, method, "PushBall", "dense", 0), [0, 1] * 6)
    cmd = [sys.executable, str(ROOT / "recipes" / "compare.py"), "--runs", str(runs)]
    cmd += ["--docs", str(docs), "--reward-types", "dense", "--seeds", "0"]
    subprocess.run([*cmd, "--methods", "airl", "airl-noig", "sac"], check=True, capture_output=True)
    text = (docs / "results.md").read_text()
    first, every = "(img/results_PushBall_dense.png)", "(img/results_PushBall_dense_all.png)"
    assert first in text and every in text and text.index(first) < text.index(every)
    assert (docs / "img" / "results_PushBall_dense_all.png").exists()
    # Only the comparison's methods: one figure.
    subprocess.run([*cmd, "--methods", "airl", "sac", "--no-keep"], check=True, capture_output=True)
    assert "_all.png" not in (docs / "results.md").read_text()


def test_entries_whose_runs_are_elsewhere_are_kept_with_their_curves(tmp_path):
    runs, docs = tmp_path / "runs", tmp_path / "docs"
    cmd = [sys.executable, str(ROOT / "recipes" / "compare.py"), "--runs", str(runs)]
    cmd += ["--docs", str(docs), "--reward-types", "dense", "--methods", "airl", "sac"]
    cmd += ["--seeds", "0"]
    write_run(compare.run_dir(runs, "sac", "PushBall", "dense", 0), [0] * 5 + [1] * 10)
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    # Another machine: only the AIRL run is here; the SAC entry and its curve come from the
    # results.json written before.
    (runs / "sac").rename(tmp_path / "elsewhere")
    write_run(compare.run_dir(runs, "airl", "PushBall", "dense", 0), [1] * 12)
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    results = json.loads((docs / "results.json").read_text())["results"]["PushBall"]["dense"]
    assert results["sac"]["episodes_to_80"] == [13] and results["airl"]["episodes_to_80"] == [10]
    assert results["sac"]["curves"][0]["success"] == [0] * 5 + [1] * 10
    assert "| sac | 1 |" in (docs / "results.md").read_text()
    # A call about another task keeps this one's entries too.
    other = [c if c != "PushBall" else "PushBox" for c in cmd] + ["--tasks", "PushBox"]
    subprocess.run(other, check=True, capture_output=True, timeout=120)
    kept = json.loads((docs / "results.json").read_text())["results"]["PushBall"]["dense"]
    assert kept["airl"]["episodes_to_80"] == [10] and kept["sac"]["episodes_to_80"] == [13]
    subprocess.run([*cmd, "--no-keep"], check=True, capture_output=True, timeout=120)
    results = json.loads((docs / "results.json").read_text())["results"]["PushBall"]["dense"]
    assert "sac" not in results


def test_the_shear_methods_add_the_signed_shear_on_screwnut_only(tmp_path):
    for method in ("airl-shear", "sac-shear"):
        line = compare.command(method, "ScrewNut", "dense", 0, 5, tmp_path, [])
        features = [a for a in line if a.startswith("env.tactile_features=")]
        # the last value of a repeated Hydra override is the one that holds
        assert features[-1] == "env.tactile_features=[mu_x,mu_y,sigma,h_x,h_y,shear_y]"
        assert f"logger.run_dir={tmp_path}/{method[:-6]}/ScrewNut-dense-shear/seed0" in line
        with pytest.raises(ValueError, match="ScrewNut"):
            compare.command(method, "PushBall", "dense", 0, 5, tmp_path, [])


@pytest.mark.parametrize("method", list(compare.METHODS))
def test_no_task_override_undoes_an_override_of_the_method(method, tmp_path):
    # A Hydra override given twice holds its last value, and the task's come after the
    # method's: a method that a task would silently undo must be refused for that task.
    overrides = compare.METHODS[method][1]
    for task in compare.TASKS:
        if not compare.defined_for(method, task):
            with pytest.raises(ValueError, match="defined for"):
                compare.command(method, task, "dense", 0, 5, tmp_path, [])
            continue
        line = compare.command(method, task, "dense", 0, 5, tmp_path, [])
        holds = dict(arg.split("=", 1) for arg in line[2:])
        for override in overrides:
            key, value = override.split("=", 1)
            assert holds[key] == value, f"{method} on {task}: {key}={holds[key]}, not {value}"


def test_the_ablations_that_name_pushball_indices_are_refused_elsewhere(tmp_path):
    for method in ("airl-notactile", "airl-pool-objig", "airl-transinv"):
        assert compare.defined_for(method, "PushBall")
        for task in ("PushBox", "ScrewNut"):
            assert not compare.defined_for(method, task)


@pytest.mark.parametrize("task", ["PushBall", "PushBox", "ScrewNut"])
@pytest.mark.parametrize("recipe", ["airl", "sac"])
def test_a_recipe_run_with_only_the_task_named_is_the_method_reported_for_it(recipe, task):
    from omegaconf import OmegaConf

    defaults = OmegaConf.load(ROOT / "recipes" / recipe / "config.yaml")
    defaults.pop("hydra", None)  # Hydra's own settings resolve only inside a Hydra app
    defaults.env.name = task
    overrides = compare.TASK_OVERRIDES.get(task, {})
    dotlist = [*overrides.get("env", []), *(overrides.get("airl", []) if recipe == "airl" else [])]
    reported = OmegaConf.merge(defaults, OmegaConf.from_dotlist(dotlist))
    assert OmegaConf.to_container(reported, resolve=True) == OmegaConf.to_container(
        defaults, resolve=True
    )
