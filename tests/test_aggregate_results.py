"""Discovery and loading of a results store: what is read, and every oddity reported."""

import csv
import json
import math

import pytest
from synthetic import write_run

from harness import store
from harness.aggregate.results import load_results
from harness.errors import UserError

GRID = {0: [1.0, 3.0], 10: [5.0, 7.0], 20: [9.0, 11.0], 30: [13.0, 15.0]}


def kinds(results):
    return [p.kind for p in results.problems]


def test_runs_are_found_anywhere_and_described_by_config(tmp_path):
    write_run(tmp_path, "smuco", "dmc/walker-walk", 0, GRID, folder="sweeps/abl_1", variant="T=5")
    write_run(tmp_path, "drq", "dmc/cheetah-run", 4, GRID, folder="not_drq")
    results = load_results(tmp_path)
    by_algo = {r.algo: r for r in results.runs}
    assert set(by_algo) == {"smuco", "drq"}
    assert by_algo["smuco"].variant == "T=5" and by_algo["drq"].seed == 4
    assert by_algo["drq"].task == "dmc/cheetah-run" and by_algo["drq"].suite == "dmc"
    assert [r.algo for r in results.plain] == ["drq"]
    assert [e.frame for e in by_algo["drq"].evaluations] == [0, 10, 20, 30]
    assert by_algo["drq"].evaluations[1].mean == 6.0
    assert results.problems == []


def test_half_written_last_line_is_dropped_and_reported(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID, state="running", half_line="40,0,1")
    results = load_results(tmp_path)
    (run,) = results.runs
    assert [e.frame for e in run.evaluations] == [0, 10, 20, 30]
    (truncated,) = [p for p in results.problems if p.kind == "truncated"]
    assert "'40,0,1'" in truncated.message and "seed_0" in truncated.where
    assert "running" in kinds(results)


def test_partial_evaluation_is_left_out_and_reported(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, {0: [1.0, 2.0], 10: [3.0]}, eval_episodes=2)
    results = load_results(tmp_path)
    assert [e.frame for e in results.runs[0].evaluations] == [0]
    (partial,) = [p for p in results.problems if p.kind == "partial"]
    assert partial.message == "1 evaluations with fewer than 2 episodes left out (frame 10: 1)"


def test_malformed_lines_are_counted_in_one_line(tmp_path):
    path = write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID)
    with open(path / "eval.csv", "a") as file:
        file.write("40,0,abc,1\n40,1,nan,1\n")
    results = load_results(tmp_path)
    (malformed,) = [p for p in results.problems if p.kind == "malformed"]
    assert malformed.message.startswith("2 eval.csv lines ignored")


def test_eval_csv_with_or_without_the_success_columns_reads_the_same(tmp_path):
    """write_run writes eval.csv as the code before `success_once`/`success_at_end` did; the
    loop's files now carry them, filled (an env that reports success) or empty (DMC)."""
    write_run(tmp_path / "old", "drq", "dmc/cheetah-run", 0, GRID)
    for name, cell in (("empty", ""), ("filled", "1")):
        path = write_run(tmp_path / name, "drq", "dmc/cheetah-run", 0, GRID)
        with open(path / "eval.csv") as f:
            evals = list(csv.DictReader(f))
        cells = {"success_once": cell, "success_at_end": cell}
        (path / "eval.csv").write_text(
            store.csv_text(store.EVAL_COLUMNS, [r | cells for r in evals])
        )
        assert (path / "eval.csv").read_text().splitlines()[0].endswith("success_at_end")
    loaded = {name: load_results(tmp_path / name) for name in ("old", "empty", "filled")}
    assert all(r.problems == [] for r in loaded.values())
    curves = {
        name: [(e.frame, e.returns.tolist()) for e in r.runs[0].evaluations]
        for name, r in loaded.items()
    }
    assert (
        curves["old"]
        == curves["empty"]
        == curves["filled"]
        == [(frame, returns) for frame, returns in GRID.items()]
    )


def test_failed_run_is_kept_apart_with_its_error(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID)
    write_run(tmp_path, "drq", "dmc/cheetah-run", 1, GRID, state="failed", error="NaN loss")
    results = load_results(tmp_path)
    assert len(results.runs) == 2 and [r.seed for r in results.usable] == [0]
    (failed,) = [p for p in results.problems if p.kind == "failed"]
    assert "NaN loss" in failed.message and "left out" in failed.message
    assert any("failed runs are left out" in line for line in results.summary_lines())


def test_a_run_without_status_but_with_curves_is_stopped(tmp_path):
    """Curves short of the budget and no status: stopped. (Curves that reach it are a copy of
    a finished run, as in results/reference/: done; tests/test_validate.py.)"""
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID, state=None, frames_total=10**6)
    results = load_results(tmp_path)
    assert results.runs[0].state == "stopped" and kinds(results) == ["stopped"]
    assert len(results.usable) == 1
    # how far it got is its last evaluation's frame, not 0 for the status it lacks
    assert results.runs[0].frames_done == 30
    assert "30/1000000 frames" in results.problems[0].message


def test_folders_without_a_usable_config_are_reported(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID)
    (tmp_path / "drq/dmc/cheetah-run/seed_1").mkdir()  # an empty folder is no run at all
    bad = tmp_path / "drq/dmc/cheetah-run/seed_2"
    bad.mkdir()
    (bad / "config.json").write_text("{not json")
    results = load_results(tmp_path)
    assert len(results.runs) == 1
    assert [(p.kind, p.where) for p in results.problems] == [
        ("broken", "drq/dmc/cheetah-run/seed_2")
    ]


def test_duplicate_runs_are_counted_once(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID)
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID, folder="copy")
    results = load_results(tmp_path)
    assert len(results.runs) == 1 and kinds(results) == ["duplicate"]


def test_out_of_range_episode_returns_are_reported(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, {0: [10.0, 1200.0], 10: [-5.0, 3.0]})
    (problem,) = load_results(tmp_path).problems
    assert problem.kind == "out of range"
    assert problem.message.startswith("2 episode returns outside [0, 1000]")


def test_bad_results_folder_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        load_results(tmp_path / "nowhere")
    with pytest.raises(UserError, match="no runs found"):
        load_results(tmp_path)


def test_score_lookup_on_and_off_the_grid(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID, eval_every=10, frames_total=30)
    (run,) = load_results(tmp_path).runs
    on = run.score_at(20)
    assert (on.value, on.eval_frame) == (10.0, 20)
    off = run.score_at(25)
    assert (off.value, off.eval_frame) == (10.0, 20) and "off grid" in off.reason
    beyond = run.score_at(35)
    assert beyond.value is None and "has reached 30 frames, not 35" in beyond.reason


def test_score_lookup_does_not_reach_back_over_a_missing_evaluation(tmp_path):
    gap = {0: [1.0], 10: [2.0], 30: [4.0]}
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, gap, eval_every=10, frames_total=30)
    (run,) = load_results(tmp_path).runs
    assert run.score_at(25).value is None
    assert "no evaluation within one interval (10)" in run.score_at(25).reason
    assert run.score_at(30).value == 4.0


def test_running_run_reaches_what_its_status_says(tmp_path):
    path = write_run(tmp_path, "drq", "dmc/cheetah-run", 0, GRID, state="running", eval_every=10)
    status = json.loads((path / "status.json").read_text())
    (path / "status.json").write_text(json.dumps({**status, "frames_done": 40}))
    (run,) = load_results(tmp_path).runs
    assert run.frames_reached == 40
    missing = run.score_at(40)
    assert missing.value is None and "last at 30" in missing.reason
    assert not math.isnan(run.score_at(39).value)
