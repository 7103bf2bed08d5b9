"""`harness validate` and the references it reads: the random policy's band, the returns
table beside reference runs, the per-seed verdict and its exit code under --check."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from harness.aggregate.references import Band, load_band, write_returns
from harness.cli import main
from harness.errors import UserError
from harness.store import RunFolder
from tests.synthetic import write_run

TASK = "dmc/cartpole-swingup"


def write_band(root, returns, task=TASK):
    path = root / "random-policy" / f"{task}.csv"
    path.parent.mkdir(parents=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("task", "episode", "return"))
        w.writerows((task, k, r) for k, r in enumerate(returns))


def curves(values: list[float], episodes: int = 5) -> dict[int, list[float]]:
    """One evaluation every 10k frames whose episodes average `values[i]`."""
    return {10_000 * i: [v] * episodes for i, v in enumerate(values)}


@pytest.fixture
def refs(tmp_path):
    root = tmp_path / "reference"
    write_band(root, [100.0, 200.0, 150.0, 50.0])  # mean 125, sd 64.55
    for seed, values in enumerate(([20, 200, 300], [30, 250, 500])):
        write_run(root / "validation", "drq", TASK, seed, curves(values), frames_total=20_000)
    return root


def test_band_is_the_k_episode_mean_interval(refs):
    band = load_band(refs, TASK)
    assert (band.mean, band.episodes) == (125.0, 4)
    assert band.std == pytest.approx(np.std([100, 200, 150, 50], ddof=1))
    low, high = band.edges(5)
    assert high - band.mean == pytest.approx(1.96 * band.std / math.sqrt(5))
    assert band.mean - low == pytest.approx(high - band.mean)
    assert load_band(refs, "dmc/reacher-easy", required=False) is None
    with pytest.raises(UserError, match="experiments/random_policy.py --task dmc/reacher-easy"):
        load_band(refs, "dmc/reacher-easy")


def test_validate_prints_returns_beside_the_references_and_verdicts(tmp_path, refs, capsys):
    runs = tmp_path / "mine"
    upper = Band(TASK, 125.0, float(np.std([100, 200, 150, 50], ddof=1)), 4).edges(5)[1]
    write_run(runs, "rad", TASK, 0, curves([10, 200, 400]), frames_total=20_000)
    write_run(runs, "rad", TASK, 1, curves([10, 300, 150]), frames_total=20_000)
    assert main(["validate", str(runs), "--reference", str(refs)]) == 0
    out = capsys.readouterr().out
    assert f"its 5-episode band is 68-{upper:.0f}" in out
    rows = [
        line.split() for line in out.splitlines() if line.strip().startswith(("0 ", "10k", "20k"))
    ]
    # frames, RAD mean ± std, DrQ's reference mean ± std, at every frame of the runs
    assert rows[1] == ["10k", "250", "±", "71", "225", "±", "35"]
    assert rows[2] == ["20k", "275", "±", "177", "400", "±", "141"]
    assert (
        f"seed 0: 200 at 10k, 400 at 20k: both above the random band (upper edge {upper:.0f})"
        in out
    )
    assert "seed 1: 300 at 10k, 150 at 20k: not both above" in out  # 150 < upper edge 182
    assert "seed mean over DrQ's reference: 1.11 at 10k, 0.69 at 20k" in out
    assert "verdict: RAD does not clear the random band" in out
    assert main(["validate", str(runs), "--reference", str(refs), "--check"]) == 1
    capsys.readouterr()
    # the reference itself learns: both seeds' last two evaluations clear the edge
    refs_runs = refs / "validation"
    assert main(["validate", str(refs_runs), "--reference", str(refs), "--check"]) == 0
    assert "verdict: DrQ learns the task" in capsys.readouterr().out


def test_validate_names_a_missing_band_and_a_bad_against(tmp_path, refs, capsys):
    runs = tmp_path / "mine"
    write_run(runs, "drq", "dmc/reacher-easy", 0, curves([1, 2]))
    assert main(["validate", str(runs), "--reference", str(refs)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no random-policy returns for dmc/reacher-easy" in err
    assert (
        main(["validate", str(runs), "--reference", str(refs), "--against", str(tmp_path / "x")])
        == 2
    )
    assert "--against" in capsys.readouterr().err


def test_a_copy_of_a_finished_runs_curves_reads_as_done(tmp_path):
    """results/reference/ keeps config.json, eval.csv and train.csv only: such a folder is
    done when its curves reach the budget, stopped when they do not."""
    done = write_run(tmp_path, "drq", TASK, 0, curves([1, 2, 3]), state=None, frames_total=20_000)
    short = write_run(tmp_path, "drq", TASK, 1, curves([1, 2]), state=None, frames_total=20_000)
    record = RunFolder(done).record()
    assert (record.state, record.frames_done, record.last_return) == ("done", 20_000, 3.0)
    assert RunFolder(short).record().state == "stopped"


def test_validate_prints_success_rates_where_the_task_reports_success(tmp_path, refs, capsys):
    sapien = "sapien/basic_manipulation-uh"
    write_band(refs, [20.0, 30.0, 10.0], task=sapien)
    write_returns(refs / "scripted-policy" / f"{sapien}.csv", sapien, [400.0, 420.0])
    runs = tmp_path / "mine"
    # (success_once, success_at_end) of 2 episodes at frames 0 and 10k, per seed.
    flags = {0: [[(0, 0), (0, 0)], [(1, 1), (1, 0)]], 1: [[(0, 0), (1, 0)], [(1, 1), (0, 0)]]}
    for seed in (0, 1):
        run = write_run(runs, "drq", sapien, seed, {0: [10, 12], 10_000: [300, 200]},
                        return_range=(0, 500))  # fmt: skip
        lines = ["frame,episode,return,length,success_once,success_at_end"] + [
            f"{frame},{k},{r},100,{once},{end}"
            for frame, returns in ((0, (10, 12)), (10_000, (300, 200)))
            for k, (r, (once, end)) in enumerate(zip(returns, flags[seed][frame // 10_000]))
        ]
        (run / "eval.csv").write_text("\n".join(lines) + "\n")
    # A DMC run's empty success columns print no success table.
    dmc = write_run(runs, "drq", TASK, 0, curves([10, 200]))
    text = (dmc / "eval.csv").read_text().splitlines()
    rows = [text[0] + ",success_once,success_at_end"] + [line + ",," for line in text[1:]]
    (dmc / "eval.csv").write_text("\n".join(rows) + "\n")
    assert main(["validate", str(runs), "--reference", str(refs)]) == 0
    out = capsys.readouterr().out
    head = "success, share of the seeds' evaluation episodes (at the last step / at some step):"
    assert out.count(head) == 1
    table = out.split(head)[1].splitlines()[1:4]
    # At 0 no episode of either seed succeeds but seed 1's second at some step (1 of 4); at 10k,
    # 2 of 4 succeed at their last step and 3 of 4 at some step.
    assert [line.split() for line in table] == [
        ["frames", "DrQ"],
        ["0", "0.00", "/", "0.25"],
        ["10k", "0.50", "/", "0.75"],
    ]
    assert out.index(head) > out.index(sapien)
    ceiling = "the scripted policy (it reads the true state: the ceiling) scores 410.0 ± 14.1"
    assert out.count(ceiling) == 1 and out.index(ceiling) > out.index(sapien)
    # At the last evaluation (10k): the seed mean, 250, against the ceiling's 410.
    assert "seed mean over the scripted policy's: 0.61 at 10k" in out
    assert "success at 10k: 0.50 of the episodes at their last step, 0.75 at some step" in out
    assert out.count("success at ") == 1  # not for the DMC task
    assert "has not learnt" not in out
