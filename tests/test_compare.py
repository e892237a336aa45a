"""recipes/compare.py: the sweeps it starts, and the report of episodes to 80 % success as the
paper counts them."""

import csv
import json
import shlex
import subprocess
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from recipes import compare

ROOT = Path(__file__).resolve().parents[1]


def write_run(path: Path, successes: list[int], finished: bool = True) -> None:
    path.mkdir(parents=True, exist_ok=True)
    with (path / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["episode", "return", "success", "wall_s"])
        writer.writeheader()
        for i, s in enumerate(successes):
            writer.writerow({"episode": i, "return": 10.0 * s - 5, "success": s, "wall_s": i})
    if finished:
        (path / "summary.json").write_text(json.dumps({"commit": "abc"}))
    (path / "config.yaml").write_text("seed: 0\n")


def test_a_run_stopped_before_its_end_names_the_commits_it_started_from(tmp_path):
    write_run(tmp_path / "run", [0, 1] * 10, finished=False)
    assert compare.read_run(tmp_path / "run")["commit"] is None  # nothing noted: unknown
    (tmp_path / "run" / "commits.txt").write_text("")
    assert compare.read_run(tmp_path / "run")["commit"] is None  # not today's commit either
    (tmp_path / "run" / "commits.txt").write_text("abc1234\ndef5678\n")
    info = compare.read_run(tmp_path / "run")
    assert info["commit"] == "abc1234+def5678" and info["finished"] is False
    assert info["machine"] is None  # a run of the code before runs noted their machine
    (tmp_path / "run" / "machines.txt").write_text(
        "CPU A (x86_64, 2 CPUs)\nCPU B (x86_64, 8 CPUs)\n"
    )
    assert (
        compare.read_run(tmp_path / "run")["machine"]
        == "CPU A (x86_64, 2 CPUs)+CPU B (x86_64, 8 CPUs)"
    )


def report(runs: Path, out: Path, *args: str) -> None:
    compare.main(["--runs", str(runs), "--out", str(out), *args])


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
    assert info["holds"] == 8 / 20  # the run is 20 episodes long: all of them


def test_holds_is_the_success_rate_of_the_last_20_episodes(tmp_path):
    write_run(tmp_path / "run", [1] * 10 + [1] * 5 + [0] * 15)
    assert compare.read_run(tmp_path / "run")["holds"] == 5 / 20


def test_a_run_that_never_gets_there_reports_null(tmp_path):
    write_run(tmp_path / "run", [1, 0] * 10)
    info = compare.read_run(tmp_path / "run")
    assert info["episodes_to_80"] is None and info["wall_to_80_s"] is None


def test_report_nests_results_by_task_reward_and_method(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    for seed in (0, 1):
        write_run(compare.run_dir(runs, "airl", "PushBall", "dense", seed), [1] * 12)
    report(runs, out, "--reward-types", "dense", "--methods", "airl", "sac", "--seeds", "0", "1")
    results = json.loads((out / "results.json").read_text())["results"]
    airl = results["PushBall"]["dense"]["airl"]
    assert airl["episodes_to_80"] == [10, 10] and airl["seeds"] == [0, 1]
    assert "sac" not in results["PushBall"]["dense"]  # no run, no entry
    assert (out / "img" / "results_PushBall_dense.png").exists()
    assert "| airl | 2 |" in (out / "results.md").read_text()


def test_the_command_under_a_table_names_the_seed_it_runs(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    for seed in (1, 2):  # a row without seed 0
        write_run(compare.run_dir(runs, "airl", "PushBall", "dense", seed), [1] * 12)
    report(runs, out, "--reward-types", "dense", "--methods", "airl", "--seeds", "0", "1", "2")
    text = (out / "results.md").read_text()
    assert "- `airl` (seed 1; the others change `seed=`)" in text
    line = text.split("- `airl` (seed 1;")[1].splitlines()[1]
    assert " seed=1 " in line


def test_the_first_figure_compares_the_learners_and_the_second_has_every_method(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    for method in ("airl", "airl-noig", "sac"):
        write_run(compare.run_dir(runs, method, "PushBall", "dense", 0), [0, 1] * 6)
    grid = ["--reward-types", "dense", "--seeds", "0"]
    report(runs, out, *grid, "--methods", "airl", "airl-noig", "sac")
    text = (out / "results.md").read_text()
    first, every = "(img/results_PushBall_dense.png)", "(img/results_PushBall_dense_all.png)"
    assert first in text and every in text and text.index(first) < text.index(every)
    assert (out / "img" / "results_PushBall_dense_all.png").exists()
    # Only the comparison's methods: one figure.
    report(runs, out, *grid, "--methods", "airl", "sac", "--no-keep")
    assert "_all.png" not in (out / "results.md").read_text()


def test_entries_whose_runs_are_elsewhere_are_kept_with_their_curves(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    grid = ["--reward-types", "dense", "--methods", "airl", "sac", "--seeds", "0"]
    write_run(compare.run_dir(runs, "sac", "PushBall", "dense", 0), [0] * 5 + [1] * 10)
    report(runs, out, *grid)
    # Another machine: only the AIRL run is here; the SAC entry and its curve come from the
    # results.json written before.
    (runs / "sac").rename(tmp_path / "elsewhere")
    write_run(compare.run_dir(runs, "airl", "PushBall", "dense", 0), [1] * 12)
    report(runs, out, *grid)
    results = json.loads((out / "results.json").read_text())["results"]["PushBall"]["dense"]
    assert results["sac"]["episodes_to_80"] == [13] and results["airl"]["episodes_to_80"] == [10]
    assert results["sac"]["curves"][0]["success"] == [0] * 5 + [1] * 10
    assert "| sac | 1 |" in (out / "results.md").read_text()
    # A call about another task keeps this one's entries too.
    report(runs, out, *grid, "--tasks", "PushBox")
    kept = json.loads((out / "results.json").read_text())["results"]["PushBall"]["dense"]
    assert kept["airl"]["episodes_to_80"] == [10] and kept["sac"]["episodes_to_80"] == [13]
    report(runs, out, *grid, "--no-keep")
    results = json.loads((out / "results.json").read_text())["results"]["PushBall"]["dense"]
    assert "sac" not in results


def test_a_seed_run_here_joins_the_kept_seeds_judged_alike(tmp_path, monkeypatch):
    runs, out = tmp_path / "runs", tmp_path / "out"
    grid = ["--reward-types", "dense", "--methods", "airl"]
    for seed in (0, 1):
        write_run(compare.run_dir(runs, "airl", "PushBall", "dense", seed), [1] * 12)
    report(runs, out, *grid, "--seeds", "0", "1")
    # Seeds 0 and 1 ran on another machine; seed 2 runs here.
    (runs / "airl").rename(tmp_path / "elsewhere")
    write_run(compare.run_dir(runs, "airl", "PushBall", "dense", 2), [0] * 5 + [1] * 10)
    report(runs, out, *grid, "--seeds", "0", "1", "2")
    airl = json.loads((out / "results.json").read_text())["results"]["PushBall"]["dense"]["airl"]
    assert airl["seeds"] == [0, 1, 2] and airl["episodes_to_80"] == [10, 10, 13]
    assert [len(c["success"]) for c in airl["curves"]] == [12, 12, 15]
    assert "| airl | 3 |" in (out / "results.md").read_text()
    # A run of today's code among kept seeds of earlier code replaces them (and the reverse).
    real = compare.earlier_because
    monkeypatch.setattr(
        compare, "earlier_because", lambda m, t, r, s, *a: None if s == 2 else real(m, t, r, s, *a)
    )
    report(runs, out, *grid, "--seeds", "2")
    airl = json.loads((out / "results.json").read_text())["results"]["PushBall"]["dense"]["airl"]
    assert airl["seeds"] == [2] and airl["earlier"] == [None]


def test_the_report_goes_to_docs_only_with_write_docs(tmp_path, monkeypatch):
    docs, runs = tmp_path / "docs", tmp_path / "runs"
    monkeypatch.setattr(compare, "DOCS", docs)
    readme = tmp_path / "README.md"  # the headline table goes between its marker lines
    readme.write_text("# title\n\n" + "\nan old table\n".join(compare.README_TABLE) + "\nrest\n")
    monkeypatch.setattr(compare, "README", readme)
    write_run(compare.run_dir(runs, "airl", "PushBall", "dense", 0), [1] * 12)
    grid = ["--runs", str(runs), "--reward-types", "dense", "--methods", "airl", "--seeds", "0"]
    compare.main(grid)
    assert not docs.exists()
    assert (runs / "report" / "results.md").exists()
    assert (runs / "report" / "results.json").exists()
    assert (runs / "report" / "img" / "results_PushBall_dense.png").exists()
    assert "an old table" in readme.read_text()
    compare.main([*grid, "--write-docs"])
    assert sorted(p.name for p in docs.iterdir()) == ["img", "results.json", "results.md"]
    text = readme.read_text()
    assert "an old table" not in text and text.startswith("# title") and text.endswith("rest\n")
    # The run's commit ("abc") is none git knows: not today's code, and the row says so.
    assert "| PushBall, dense | AIRL (earlier code) | 10 | 1.00 | 12 of 12 |" in text
    with pytest.raises(SystemExit):
        compare.main([*grid, "--write-docs", "--out", str(tmp_path / "out")])


def head_commit() -> str:
    return subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()


def write_todays_run(runs: Path, method: str, seed: int, **changes) -> None:
    """A run of today's code: HEAD's commit and the settings today's command saves, less
    ``changes`` (dotted keys with "__" for "."), and 12 successes."""
    path = compare.run_dir(runs, method, "PushBall", "dense", seed)
    write_run(path, [1] * 12)
    settings = OmegaConf.create(compare.todays_settings(method, "PushBall", "dense", seed, ()))
    for key, value in changes.items():
        OmegaConf.update(settings, key.replace("__", "."), value)
    OmegaConf.save(settings, path / "config.yaml")
    (path / "summary.json").write_text(json.dumps({"commit": head_commit()}))


def test_the_first_table_holds_only_runs_of_todays_code_and_settings(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    write_todays_run(runs, "airl", 0)
    write_todays_run(runs, "airl-noig", 0, planner__expl_scale=0.5)  # not what -noig runs
    write_run(compare.run_dir(runs, "airl-h15", "PushBall", "dense", 0), [1] * 12)  # "abc"
    methods = ["--methods", "airl", "airl-noig", "airl-h15"]
    report(runs, out, "--reward-types", "dense", *methods, "--seeds", "0")
    text = (out / "results.md").read_text()
    today, earlier = text.split("Runs of earlier code or settings")
    assert "| airl | 1 |" in today and "airl-noig" not in today and "airl-h15" not in today
    assert "planner.expl_scale: 0.5 -> 0" in earlier and "a commit git does not know" in earlier
    results = json.loads((out / "results.json").read_text())["results"]["PushBall"]["dense"]
    assert results["airl"]["earlier"] == [None]
    assert results["airl-h15"]["earlier"] == ["a commit git does not know"]


def first_commit() -> str:
    shallow = subprocess.run(
        ["git", "rev-parse", "--is-shallow-repository"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    if shallow == "true":
        pytest.skip("a shallow clone holds no earlier commit")
    return subprocess.run(
        ["git", "rev-list", "--max-parents=0", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.split()[0][:7]


def test_the_defaults_of_a_commit_that_matched_the_fixed_seed_run_are_todays(tmp_path, monkeypatch):
    earlier, head = first_commit(), head_commit()
    saved = compare.todays_settings("airl", "PushBall", "dense", 0, ())
    reference = tmp_path / "airl_fixed_seed.json"
    monkeypatch.setattr(compare, "FIXED_SEED_REFERENCES", tmp_path)

    def because(method="airl", commit=earlier):
        return compare.earlier_because(method, "PushBall", "dense", 0, commit, saved)

    assert because() == "run code changed since"  # no reference
    reference.write_text(json.dumps({"matched": [{"commit": head}]}))
    assert because() == "run code changed since"  # today's matched, the run's did not
    reference.write_text(json.dumps({"matched": [{"commit": earlier}, {"commit": head}]}))
    assert because() is None
    # A setting added since the run's commit: the fixed-seed run had it at today's value and
    # computed what the run's code did. A setting that differs is still a difference.
    older = {**saved, "planner": {k: v for k, v in saved["planner"].items() if k != "time_limit"}}
    assert compare.earlier_because("airl", "PushBall", "dense", 0, earlier, older) is None
    assert compare.earlier_because("airl", "PushBall", "dense", 0, head, older) == (
        "settings without planner.time_limit = False"
    )  # today's code with a setting missing is not what today's command runs
    other_gain = {**saved, "planner": {**saved["planner"], "expl_scale": 0.0}}
    assert compare.earlier_because("airl", "PushBall", "dense", 0, earlier, other_gain) == (
        "settings planner.expl_scale: 0.0 -> 1.0"
    )
    # The reference runs the defaults: a method with other settings is not vouched for.
    assert because("airl-noig") == "run code changed since"
    reference.write_text(json.dumps({"matched": [{"commit": earlier}]}))
    assert because() == "run code changed since"  # the run's matched, today's did not
    # Each method's own reference: SAC's says nothing of AIRL's, nor AIRL's of SAC's.
    sac = compare.todays_settings("sac", "PushBall", "dense", 0, ())
    both = json.dumps({"matched": [{"commit": earlier}, {"commit": head}]})
    (tmp_path / "sac_fixed_seed.json").write_text(both)
    assert compare.earlier_because("sac", "PushBall", "dense", 0, earlier, sac) is None
    assert because() == "run code changed since"
    (tmp_path / "sac_fixed_seed.json").unlink()
    reference.write_text(both)
    assert compare.earlier_because("sac", "PushBall", "dense", 0, earlier, sac) == (
        "run code changed since"
    )
    # A further machine's reference beside the first, linked to it by a commit of the same run
    # code in both; without that commit, nothing links the run's to today's.
    other = tmp_path / "airl_fixed_seed_amd-epyc-avx512.json"
    reference.write_text(json.dumps({"matched": [{"commit": earlier}]}))
    other.write_text(json.dumps({"matched": [{"commit": head}]}))
    assert because() == "run code changed since"
    reference.write_text(json.dumps({"matched": [{"commit": earlier}, {"commit": head}]}))
    assert because() is None
    reference.write_text(json.dumps({"matched": [{"commit": earlier}]}))
    other.write_text(both)
    assert because() is None  # both in the other machine's


def test_references_of_two_machines_link_through_a_commit_of_the_same_code(tmp_path, monkeypatch):
    # Commits by name, and their run code: b and c are one code, d and e another.
    code = {"a": 1, "b": 2, "c": 2, "d": 3, "e": 3, "HEAD": 3, "z": 4}
    monkeypatch.setattr(compare, "FIXED_SEED_REFERENCES", tmp_path)
    monkeypatch.setattr(
        compare, "code_changed", lambda x, y="HEAD": None if code[x] == code[y] else "changed"
    )

    def write(name, *commits):
        matched = [{"commit": c} for c in commits]
        (tmp_path / name).write_text(json.dumps({"matched": matched}))

    write("airl_fixed_seed.json", "a", "b")  # a and b matched on the first machine
    write("airl_fixed_seed_other.json", "c", "d")  # c and d on another
    assert compare.matched_reference("a")  # a ~ b, b's code is c's, c ~ d, d's code is today's
    assert compare.matched_reference("e")  # today's code itself
    assert not compare.matched_reference("z")  # in no reference
    write("airl_fixed_seed_other.json", "d")  # nothing links the two any more
    assert not compare.matched_reference("a")
    # Another method's references are not this one's.
    write("airl-shear_fixed_seed.json", "a", "d")
    assert not compare.matched_reference("a") and compare.matched_reference("a", "airl-shear")


def test_a_part_added_since_and_off_today_is_not_a_difference():
    # The defaults of commit d95e296: neither the policy prior nor the terminal value.
    method = "airl-noprior-novalue"
    saved = compare.todays_settings(method, "PushBall", "dense", 0, ())

    def because(settings):
        return compare.earlier_because(method, "PushBall", "dense", 0, head_commit(), settings)

    older = {k: v for k, v in saved.items() if k != "prior"}  # before the policy prior
    assert because(older) is None
    older["value"] = {k: v for k, v in saved["value"].items() if k != "pessimism"}
    assert because(older) is None
    older["planner"] = {k: v for k, v in saved["planner"].items() if k != "estimator"}
    assert because(older) == "settings without planner.estimator = 'bhattacharyya'"
    # The prior is on in today's defaults: a run without its settings ran without it.
    older = {k: v for k, v in compare.todays_settings("airl", "PushBall", "dense", 0, ()).items()}
    del older["prior"]
    assert "without prior.enabled = True" in compare.earlier_because(
        "airl", "PushBall", "dense", 0, head_commit(), older
    )


def test_a_dirty_or_changed_commit_is_not_todays_code():
    assert compare.code_changed(head_commit()) is None
    assert compare.earlier_because("airl", "PushBall", "dense", 0, "x-dirty", {"seed": 0}) == (
        "started beside uncommitted changes"
    )
    # The first commit: its run code is not HEAD's (a shallow clone has no history to ask).
    assert compare.code_changed(first_commit()) == "run code changed since"


def test_a_resumed_run_is_todays_code_only_where_every_start_was():
    # recipes.common.run.run_commits joins each start's commit with "+".
    saved = compare.todays_settings("airl-noig", "PushBall", "dense", 0, ())

    def because(commit):
        return compare.earlier_because("airl-noig", "PushBall", "dense", 0, commit, saved)

    head = head_commit()
    assert because(f"{head}+{head}") is None
    assert because(f"{first_commit()}+{head}") == "run code changed since"
    assert because(f"{head}+{head}-dirty") == "started beside uncommitted changes"


def test_the_readmes_headline_table_is_the_one_results_json_gives():
    # Written by --write-docs; a hand edit of either would part them.
    results = json.loads((compare.DOCS / "results.json").read_text())["results"]
    start, end = compare.README_TABLE
    shipped = compare.README.read_text().split(start, 1)[1].split(end, 1)[0].strip()
    assert shipped.splitlines() == compare.headline_table(results)


def test_the_default_report_folder_is_under_runs_not_docs():
    assert compare.build_parser().get_default("out") is None  # main(): <runs>/report
    assert compare.build_parser().get_default("write_docs") is False


def test_help_explains_every_flag_and_names_every_method(capsys):
    parser = compare.build_parser()
    for action in parser._actions:
        assert action.help, f"{action.option_strings} has no help"
    with pytest.raises(SystemExit):
        compare.main(["--help"])
    text = capsys.readouterr().out
    assert set(compare.DESCRIPTIONS) == set(compare.METHODS)
    for method, description in compare.DESCRIPTIONS.items():
        assert f"  {method:<18} {description}\n" in text
    for launcher in compare.LAUNCHERS:
        assert launcher in text


def job(line: list[str], **sweep: str) -> list[str]:
    """One job of a multirun command line: its overrides, each sweep replaced by one value."""
    overrides = OverridesParser.create().parse_overrides(line[line.index("--multirun") + 1 :])
    assert {o.key_or_group for o in overrides if o.is_sweep_override()} == set(sweep)
    return [
        f"{o.key_or_group}={sweep[o.key_or_group]}" if o.is_sweep_override() else o.input_line
        for o in overrides
    ]


def compose_job(recipe: str, overrides: list[str]):
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "recipes" / recipe)):
        return compose("config", overrides=overrides, return_hydra_config=True)


def test_a_joblib_sweep_is_one_multirun_over_seeds_and_reward_types(tmp_path):
    line = compare.multirun_command(
        "airl-white-onestep",
        "PushBox",
        ["dense", "sparse"],
        [0, 1, 2],
        7,
        tmp_path,
        ["eval.every=0"],
        launcher="joblib",
        jobs=3,
    )
    overrides = OverridesParser.create().parse_overrides(line[line.index("--multirun") + 1 :])
    sweeps = {
        o.key_or_group: list(o.sweep_string_iterator()) for o in overrides if o.is_sweep_override()
    }
    assert sweeps == {"seed": ["0", "1", "2"], "env.kwargs.reward_type": ["dense", "sparse"]}
    assert "hydra/launcher=joblib" in line and "hydra.launcher.n_jobs=3" in line
    assert line[-1] == "eval.every=0"  # --extra comes last, and so holds
    # Each job composes in the recipe's config, into the run folder the report reads.
    cfg = compose_job("airl", job(line, seed="1", **{"env.kwargs.reward_type": "sparse"}))
    assert cfg.logger.run_dir == str(
        compare.run_dir(tmp_path, "airl-white-onestep", "PushBox", "sparse", 1)
    )
    assert cfg.seed == 1 and cfg.env.kwargs.reward_type == "sparse" and cfg.resume
    assert cfg.collector.episodes == 7 and cfg.planner.noise_beta == 0
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher") and cfg.hydra.launcher.n_jobs == 3
    assert cfg.hydra.sweep.dir == str(compare.sweep_dir(tmp_path, "airl-white-onestep", "PushBox"))
    assert cfg.hydra.sweep.subdir == "sparse-seed1"


def test_a_slurm_sweep_is_the_same_multirun_with_the_submitit_launcher(tmp_path):
    local = compare.multirun_command("sac", "PushBall", ["dense"], [0, 1], 5, tmp_path, [])
    line = compare.multirun_command(
        "sac",
        "PushBall",
        ["dense"],
        [0, 1],
        5,
        tmp_path,
        ["hydra.launcher.partition=cpu"],
        launcher="slurm",
        jobs=8,
    )
    assert "hydra/launcher=slurm" in line and "hydra.launcher.array_parallelism=8" in line
    swapped = {"hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "hydra/launcher=slurm"}
    swapped |= {"hydra.launcher.array_parallelism=8", "hydra.launcher.partition=cpu"}
    assert [a for a in local if a not in swapped] == [a for a in line if a not in swapped]
    unset = compare.multirun_command("sac", "PushBall", ["dense"], [0], 5, tmp_path, [], "slurm")
    assert not any("array_parallelism" in a for a in unset)  # slurm.yaml's then holds
    for recipe in ("airl", "sac"):
        text = (ROOT / "recipes" / recipe / "hydra" / "launcher" / "slurm.yaml").read_text()
        assert "- submitit_slurm" in text
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    cfg = compose_job("sac", job(line, seed="1"))
    assert cfg.hydra.launcher.partition == "cpu" and cfg.hydra.launcher.array_parallelism == 8
    assert cfg.logger.run_dir == str(compare.run_dir(tmp_path, "sac", "PushBall", "dense", 1))


def test_run_starts_only_the_unfinished_runs(tmp_path, capsys):
    runs = tmp_path / "runs"
    write_run(compare.run_dir(runs, "sac", "PushBall", "dense", 0), [0] * 4)
    write_run(compare.run_dir(runs, "sac", "PushBall", "dense", 1), [0] * 3, finished=False)
    grid = ["--runs", str(runs), "--methods", "sac", "airl", "--seeds", "0", "1"]
    compare.main([*grid, "--run", "--dry-run", "--episodes-sac", "4"])
    lines = [shlex.split(s) for s in capsys.readouterr().out.splitlines() if "--multirun" in s]

    def value(line, key):
        return next(a.split("=", 1)[1] for a in line if a.startswith(f"{key}="))

    sweeps = [
        (Path(value(a, "hydra.sweep.dir").strip('"')).parent.name, value(a, "seed"))
        + (value(a, "env.kwargs.reward_type"),)
        for a in lines
    ]
    assert sweeps == [
        # seed 0 dense finished: dense needs seed 1 only (resumed), sparse both
        ("sac", "1", "dense"),
        ("sac", "0,1", "sparse"),
        ("airl", "0,1", "dense,sparse"),
    ]
    assert all("resume=true" in a for a in lines)
    assert not (runs / "report").exists()  # a dry run reports nothing either
    for r, s in [("dense", 1), ("sparse", 0), ("sparse", 1)]:
        write_run(compare.run_dir(runs, "sac", "PushBall", r, s), [0] * 4)
    sac_grid = ["--runs", str(runs), "--methods", "sac", "--seeds", "0", "1", "--run"]
    compare.main([*sac_grid, "--dry-run", "--episodes-sac", "4"])
    assert "nothing to run" in capsys.readouterr().out
    # a finished SAC run shorter than asked, which has not held 80 %, resumes to it
    compare.main([*sac_grid, "--dry-run", "--episodes-sac", "5"])
    assert "seed=0,1" in capsys.readouterr().out


def test_held_at_is_the_episode_by_which_80_percent_held_50_episodes(tmp_path):
    # 8 of every 10 episodes succeed from episode 21 on: windows at 80 % from the one that
    # ends at episode 29 (episodes 20-29 hold 8), so the 50th in a row ends at episode 78.
    successes = [0] * 20 + [1, 1, 1, 1, 0, 1, 1, 1, 1, 0] * 7
    write_run(tmp_path / "run", successes)
    info = compare.read_run(tmp_path / "run")
    assert info["episodes_to_80"] == 29 and info["held_at"] == 78
    write_run(tmp_path / "short", successes[:77])
    assert compare.read_run(tmp_path / "short")["held_at"] is None
    # one window below 80 % breaks the streak
    broken = successes[:60] + [0, 0] + successes[62:]
    write_run(tmp_path / "broken", broken)
    assert compare.read_run(tmp_path / "broken")["held_at"] is None


def test_sac_runs_go_in_stages_and_end_once_they_have_held(tmp_path, monkeypatch, capsys):
    assert compare.stages("sac", 1000) == [*compare.SAC_STAGES, 1000]
    assert compare.stages("sac", 200) == [150, 200] and compare.stages("airl", 100) == [100]
    runs = tmp_path / "runs"
    held = [0] * 10 + [1] * 140  # held 80 % for 50 episodes by episode 68
    never = [0] * 150
    started = []

    def fake_sweeps(lines, launcher, runs_root):
        # Each run of a multirun "runs" to its collector.episodes: held ones succeed throughout.
        for line in (line for group in lines.values() for line in group):
            args = dict(a.split("=", 1) for a in line if "=" in a and not a.startswith("-"))
            episodes = int(args["collector.episodes"])
            for seed in args["seed"].split(","):
                started.append((seed, episodes))
                path = compare.run_dir(runs_root, "sac", "PushBall", "dense", seed)
                write_run(path, (held if seed == "0" else never * 10)[:episodes])
        return []

    monkeypatch.setattr(compare, "run_sweeps", fake_sweeps)
    monkeypatch.setattr(compare, "launcher_missing", lambda launcher: None)
    grid = ["--runs", str(runs), "--methods", "sac", "--reward-types", "dense", "--seeds", "0", "1"]
    compare.main([*grid, "--run", "--dry-run", "--episodes-sac", "300"])
    out = capsys.readouterr().out
    assert "collector.episodes=150" in out and "resume to 300 episodes" in out
    assert started == []  # a dry run starts nothing
    compare.main([*grid, "--run", "--episodes-sac", "300"])
    # seed 0 held by 150 and ended there; seed 1 went on to 300
    assert started == [("0", 150), ("1", 150), ("1", 300)]
    assert [
        compare.read_run(compare.run_dir(runs, "sac", "PushBall", "dense", s))["episodes"]
        for s in (0, 1)
    ] == [150, 300]
    capsys.readouterr()
    compare.main([*grid, "--run", "--dry-run", "--episodes-sac", "300"])
    assert "nothing to run" in capsys.readouterr().out


def test_a_sweep_in_extra_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        compare.main(["--runs", str(tmp_path), "--run", "--extra", "planner.expl_scale=0,0.01"])
    assert "planner.expl_scale=0,0.01: a sweep" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
    compare.main(
        [
            "--runs",
            str(tmp_path),
            "--run",
            "--dry-run",
            "--extra",
            "env.tactile_features=[mu_x,sigma]",
        ]
    )
    assert "'env.tactile_features=[mu_x,sigma]'" in capsys.readouterr().out  # a list, not a sweep


def test_a_launcher_without_its_plugin_is_named_before_anything_runs(tmp_path, monkeypatch):
    runs = tmp_path / "runs"
    missing = ("hydra/launcher=slurm", "array_parallelism", "no_such_plugin", "pip install X")
    monkeypatch.setitem(compare.LAUNCHERS, "slurm", missing)
    with pytest.raises(SystemExit, match="no_such_plugin: pip install X"):
        compare.main(["--runs", str(runs), "--methods", "sac", "--run", "--launcher", "slurm"])
    assert not runs.exists()


@pytest.mark.slow  # about 50 s: two SAC runs of one episode, side by side
def test_a_joblib_sweep_runs_and_is_reported(tmp_path, capsys):
    runs = tmp_path / "runs"
    grid = ["--runs", str(runs), "--methods", "sac", "--reward-types", "dense", "--seeds", "0", "1"]
    compare.main([*grid, "--run", "--launcher", "joblib", "--jobs", "2", "--episodes-sac", "1"])
    results = json.loads((runs / "report" / "results.json").read_text())["results"]
    sac = results["PushBall"]["dense"]["sac"]
    assert sac["seeds"] == [0, 1] and sac["episodes"] == [1, 1] and sac["finished"] == [True, True]
    assert (compare.sweep_dir(runs, "sac", "PushBall") / "sweep.log").exists()
    assert (compare.sweep_dir(runs, "sac", "PushBall") / "dense-seed1" / ".hydra").is_dir()
    capsys.readouterr()
    compare.main([*grid, "--run", "--dry-run"])
    assert "nothing to run" in capsys.readouterr().out


def test_the_shear_methods_add_the_signed_shear_on_screwnut_only(tmp_path):
    for method in ("airl-shear", "sac-shear"):
        line = compare.command(method, "ScrewNut", "dense", 0, 5, tmp_path, [])
        features = [a for a in line if a.startswith("env.tactile_features=")]
        # the last value of a repeated Hydra override is the one that holds
        assert features[-1] == "env.tactile_features=[mu_x,mu_y,sigma,h_x,h_y,shear_y]"
        assert f"logger.run_dir={tmp_path}/{method[:-6]}/ScrewNut-dense-shear/seed0" in line
        with pytest.raises(ValueError, match="ScrewNut"):
            compare.command(method, "PushBall", "dense", 0, 5, tmp_path, [])


@pytest.mark.parametrize("method", [m for m in compare.METHODS if "-shear" in m])
def test_every_method_named_for_the_shear_reads_it_on_screwnut_alone(method, tmp_path):
    line = compare.overrides(method, "ScrewNut")
    assert compare.SCREW_SHEAR_FEATURES in line
    assert compare.METHOD_TASKS.get(method) == ("ScrewNut",)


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
        line = compare.overrides(method, task)
        holds = dict(arg.split("=", 1) for arg in line)
        for override in overrides:
            key, value = override.split("=", 1)
            assert holds[key] == value, f"{method} on {task}: {key}={holds[key]}, not {value}"


def test_the_ablations_that_name_push_task_parts_are_refused_elsewhere(tmp_path):
    for method in ("airl-notactile", "airl-pool-objig", "airl-transinv"):
        assert compare.defined_for(method, "PushBall") and compare.defined_for(method, "PushBox")
        assert not compare.defined_for(method, "ScrewNut")


@pytest.mark.parametrize("task", ["PushBall", "PushBox", "ScrewNut"])
@pytest.mark.parametrize("recipe", ["airl", "sac"])
def test_a_recipe_run_with_only_the_task_named_is_the_method_reported_for_it(recipe, task):
    defaults = OmegaConf.load(ROOT / "recipes" / recipe / "config.yaml")
    defaults.pop("hydra", None)  # Hydra's own settings resolve only inside a Hydra app
    defaults.env.name = task
    overrides = compare.TASK_OVERRIDES.get(task, {})
    dotlist = [*overrides.get("env", []), *(overrides.get("airl", []) if recipe == "airl" else [])]
    reported = OmegaConf.merge(defaults, OmegaConf.from_dotlist(dotlist))
    assert OmegaConf.to_container(reported, resolve=True) == OmegaConf.to_container(
        defaults, resolve=True
    )


def test_every_method_sets_only_keys_its_recipe_has_on_every_task_it_is_defined_for(tmp_path):
    # Each method's multirun on each of its tasks is a valid command line for its recipe: the
    # recipe's config (composed once) has every key it sets, as Hydra would check.
    for recipe in ("airl", "sac"):
        config = compose_job(recipe, [])
        OmegaConf.set_struct(config, True)
        for method in (m for m, (r, _, _) in compare.METHODS.items() if r == recipe):
            for task in filter(lambda t: compare.defined_for(method, t), compare.TASKS):
                line = compare.multirun_command(method, task, ["dense"], [0, 1], 3, tmp_path, [])
                cfg = config.copy()
                for o in OverridesParser.create().parse_overrides(job(line, seed="0")):
                    if not o.key_or_group.startswith("hydra"):
                        OmegaConf.update(cfg, o.key_or_group, o.value(), merge=False)
                assert cfg.env.name == task and cfg.collector.episodes == 3


def test_the_goal_table_checks_each_seed_against_the_goal_and_sac():
    airl = {"episodes_to_80": [40, 60, None], "holds": [0.95, 0.9, 0.2], "earlier": [None] * 3}
    sac = {"episodes_to_80": [400, 250, 300], "earlier": ["run code changed since"] * 3}
    # SAC learnt the screwing by episode 48 where it did, and never in 1000 episodes in one
    # seed: its ratio there is more than 1000 / 40; in none can it be 5 (13 episodes at least).
    screw_sac = {"episodes_to_80": [None, 48, 30], "episodes": [1000, 300, 300]}
    results = {
        "PushBall": {"dense": {"airl": airl, "sac": sac}, "sparse": {"sac": sac}},
        "ScrewNut": {
            "dense": {
                "airl-shear": {**airl, "earlier": ["run code changed since"]},
                "sac-shear": screw_sac,
            }
        },
    }
    rows = [line for line in compare.goal_table(results) if line.startswith("| PushBall, dense")]
    # 60 episodes is past the dense goal's 50; 0.9 holds; SAC took 10x and 4.2x as many.
    row = "| PushBall, dense | yes, no, no | yes, yes, no | 10.0, 4.2, - "
    row += "| AIRL today's, SAC earlier code |"
    assert rows == [row]
    text = "\n".join(compare.goal_table(results))
    assert "| PushBall, sparse | - | - | - | no run of the defaults |" in text
    screw = "| ScrewNut, dense, signed shear | yes, no, no | yes, yes, no | > 25.0, 0.8, - "
    assert screw + "| AIRL earlier code, SAC today's |" in text
    assert compare.earliest_to_80() == 13  # 5 random episodes, then 8 of a window of 10
    ceiling = "ScrewNut, dense, signed shear: SAC reached 80 % by episode 48 in every seed that did"
    assert ceiling in text and "at most 3.7 times, short of the goal's 5." in text
    assert "PushBall, dense: SAC reached" not in text  # 400 / 13 allows 5 times


def test_the_goal_plot_draws_each_seed_of_the_pair_and_nothing_without_curves(tmp_path):
    curve = {"return": [0.0] * 30, "success": [0] * 10 + [1] * 20}
    airl = {"seeds": [0, 1], "curves": [curve, curve], "earlier": [None, None]}
    sac = {"seeds": [0], "curves": [curve], "earlier": ["run code changed since"]}
    out = tmp_path / "goal.png"
    assert compare.goal_plot({"PushBall": {"dense": {"airl": airl, "sac": sac}}}, out)
    assert out.stat().st_size > 0
    # An entry of summaries alone (no per-episode curves) has nothing to draw.
    bare = {k: v for k, v in airl.items() if k != "curves"}
    assert not compare.goal_plot({"PushBall": {"dense": {"airl": bare}}}, tmp_path / "no.png")
    assert not (tmp_path / "no.png").exists()
