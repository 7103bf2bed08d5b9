"""rliable statistics: hand-made aggregates, normalisation, seeding and the written outputs."""

import csv

import numpy as np
from rliable import metrics
from synthetic import write_run

from harness.aggregate.cli import main
from harness.aggregate.results import load_results
from harness.aggregate.stats import compute_stats, probability_of_improvement

# per-seed returns at frame 100 (one episode each): algo -> task -> seeds
SCORES = {
    "drq": {"dmc/cheetah-run": [100, 200, 300, 400], "dmc/walker-walk": [500, 600, 700, 800]},
    "smuco": {"dmc/cheetah-run": [350, 450, 150, 900], "dmc/walker-walk": [650, 1000, 250, 50]},
}


def make_store(root, scores=SCORES):
    for algo, tasks in scores.items():
        for task, values in tasks.items():
            for seed, value in enumerate(values):
                evaluations = {0: [value / 10], 50: [value / 2], 100: [float(value)]}
                write_run(root, algo, task, seed, evaluations)
    return load_results(root).plain


def test_aggregates_on_a_hand_made_case(tmp_path):
    result, problems = compute_stats(make_store(tmp_path), 100, seed=0, reps=50)
    drq = result.aggregates["drq"]
    # normalised drq scores: 0.1 ... 0.8; the middle half is 0.3, 0.4, 0.5, 0.6
    assert np.isclose(drq["IQM"].point, 0.45)
    assert np.isclose(drq["Median"].point, (0.25 + 0.65) / 2)
    assert np.isclose(drq["Mean"].point, 0.45)
    assert np.isclose(drq["Optimality gap"].point, 0.55)
    smuco = result.aggregates["smuco"]
    # smuco's sorted scores: .05 .15 .25 .35 .45 .65 .9 1.0; middle half .25 .35 .45 .65
    assert np.isclose(smuco["IQM"].point, (0.25 + 0.35 + 0.45 + 0.65) / 4)
    assert np.isclose(smuco["Optimality gap"].point, 1 - (3.8 / 8))
    for interval in [*drq.values(), *smuco.values()]:
        assert interval.low <= interval.point + 1e-12 and interval.point <= interval.high + 1e-12
    # P(smuco > drq) on cheetah-run: 12 of 16 pairs; on walker-walk: 6 of 16
    assert np.isclose(result.improvement["drq"].point, (12 / 16 + 6 / 16) / 2)
    assert result.tasks == ["dmc/cheetah-run", "dmc/walker-walk"]
    assert [f for f, _ in result.curve["drq"]] == [0, 50, 100]
    assert np.isclose(result.curve["drq"][-1][1].point, 0.45)
    assert result.profiles["drq"][0][0] == 1.0 and problems == []


def test_same_seed_same_intervals_and_the_global_generator_is_restored(tmp_path):
    runs = make_store(tmp_path)
    np.random.seed(1234)
    expected_next = np.random.random_sample()
    np.random.seed(1234)
    first, _ = compute_stats(runs, 100, seed=7, reps=40)
    assert np.random.random_sample() == expected_next
    second, _ = compute_stats(runs, 100, seed=7, reps=40)
    other, _ = compute_stats(runs, 100, seed=8, reps=40)

    def numbers(result):
        values = [(iv.low, iv.high) for m in result.aggregates.values() for iv in m.values()]
        values += [(iv.low, iv.high) for iv in result.improvement.values()]
        values += [tuple(p[1]) + tuple(p[2]) for p in result.profiles.values()]
        values += [(iv.low, iv.high) for c in result.curve.values() for _, iv in c]
        return values

    assert numbers(first) == numbers(second)
    assert numbers(first) != numbers(other)


def test_fast_probability_of_improvement_matches_rliable():
    rng = np.random.default_rng(0)
    x = rng.integers(0, 5, size=(4, 3)).astype(float)
    y = rng.integers(0, 5, size=(6, 3)).astype(float)
    assert np.isclose(probability_of_improvement(x, y), metrics.probability_of_improvement(x, y))
    assert np.isclose(probability_of_improvement(x, x), 0.5)


def test_sapien_normalised_by_its_return_range_and_unknown_ranges_left_out(tmp_path):
    for algo, value in (("drq", 2.0), ("smuco", 8.0)):
        write_run(
            tmp_path,
            algo,
            "sapien/basic_manipulation-uh",
            0,
            {0: [0.0], 100: [value]},
            return_range=[0, 10],
        )
        write_run(tmp_path, algo, "sapien/basic_manipulation-ud", 0, {0: [0.0], 100: [value]})
    result, problems = compute_stats(load_results(tmp_path).plain, 100, seed=0, reps=10)
    assert result.tasks == ["sapien/basic_manipulation-uh"]
    assert result.bounds == {"sapien/basic_manipulation-uh": (0.0, 10.0)}
    assert np.isclose(result.aggregates["smuco"]["Mean"].point, 0.8)
    (unknown,) = [p for p in problems if p.kind == "range unknown"]
    assert unknown.where == "sapien/basic_manipulation-ud"


def test_unequal_seed_counts_and_missing_tasks_are_said(tmp_path):
    scores = {
        "drq": {"dmc/cheetah-run": [100, 200, 300], "dmc/walker-walk": [500, 600]},
        "smuco": {"dmc/cheetah-run": [400, 500], "dmc/walker-walk": [700, 800]},
    }
    make_store(tmp_path, scores)
    write_run(tmp_path, "smuco", "dmc/finger-spin", 0, {0: [1.0], 100: [2.0]})
    result, problems = compute_stats(load_results(tmp_path).plain, 100, seed=0, reps=10)
    assert result.runs_per_algo == {"drq": 2, "smuco": 2}
    assert np.isclose(result.aggregates["drq"]["Mean"].point, (0.15 + 0.55) / 2)
    lines = [p.line() for p in problems]
    assert (
        "fewer seeds: drq: 2 runs per task used (the fewest any task has); left out: dmc/cheetah-run seeds [2]"
        in lines
    )
    assert any(
        line.startswith("excluded: dmc/finger-spin: no score at 100 frames from drq")
        for line in lines
    )


def test_stats_command_writes_csv_and_figures(tmp_path, capsys):
    store, out = tmp_path / "results", tmp_path / "out"
    make_store(store)
    args = [
        "stats",
        str(store),
        "--frames",
        "100",
        "--out",
        str(out),
        "--reps",
        "30",
        "--seed",
        "3",
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "statistics at 100 frames over 2 tasks" in printed and "P(smuco > drq)" in printed
    # the metrics as a table on the terminal: drq's IQM and optimality gap (see above)
    (drq,) = [line for line in printed.splitlines() if line.startswith("| DrQ ")]
    cells = [c.strip() for c in drq.strip("|").split("|")]
    assert cells[:2] == ["DrQ", "4"] and len(cells) == 6
    assert cells[2].startswith("0.450 [") and cells[5].startswith("0.550 [")
    with open(out / "stats.csv") as file:
        rows = list(csv.DictReader(file))
    iqm = next(
        r
        for r in rows
        if r["section"] == "aggregate" and r["metric"] == "IQM" and r["algo"] == "drq"
    )
    assert np.isclose(float(iqm["point"]), 0.45)
    assert {r["section"] for r in rows} == {
        "aggregate",
        "profile",
        "improvement",
        "sample_efficiency",
    }
    for stem in (
        "stats_aggregates",
        "stats_profiles",
        "stats_improvement",
        "stats_sample_efficiency",
    ):
        assert (out / f"{stem}.png").is_file() and (out / f"{stem}.pdf").is_file()
    first = (out / "stats.csv").read_text()
    assert main(args) == 0
    assert (out / "stats.csv").read_text() == first


def test_stats_needs_a_frame_that_some_task_has(tmp_path, capsys):
    store = tmp_path / "results"
    make_store(store)
    assert main(["stats", str(store), "--frames", "500000", "--out", str(tmp_path / "o")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "at 500000 frames" in line and "reach at most 100 frames" in line
    args = ["stats", str(store), "--frames", "100", "--algos", "dqn", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "--algos: dqn not among the runs; choose from drq, smuco" in capsys.readouterr().err
