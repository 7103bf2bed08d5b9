"""Paper vs ours: the shipped Table 2, the difference, and every out-of-range number flagged."""

import csv
import io

from synthetic import write_run

from harness.aggregate.cli import main
from harness.aggregate.compare import (
    PAPER_TABLE,
    compare,
    load_paper_table,
    render_csv,
    render_markdown,
)
from harness.aggregate.results import load_results

# the paper's means outside DMC's [0, 1000], named in the paper README
PAPER_OUT_OF_RANGE = {
    (500000, "dmc/cheetah-run", "smuco"),
    (500000, "dmc/walker-walk", "smuco"),
    (500000, "dmc/ball_in_cup-catch", "dribo"),
    (500000, "dmc/ball_in_cup-catch", "rad"),
}


def test_shipped_paper_table_is_complete():
    paper = load_paper_table(PAPER_TABLE)
    keys = {(e.steps, e.task, e.algo) for e in paper}
    assert len(paper) == len(keys) == 12 * 7 * 2 - 7
    assert not any(k[0] == 100000 and k[1] == "sapien/basic_manipulation-uhd" for k in keys)
    by_key = {(e.steps, e.task, e.algo): e for e in paper}
    assert (
        by_key[500000, "dmc/cheetah-run", "smuco"].mean,
        by_key[500000, "dmc/cheetah-run", "smuco"].std,
    ) == (1019, 107)
    assert by_key[100000, "sapien/basic_manipulation-hd", "smuco"].mean == 222


def test_exactly_the_papers_impossible_numbers_are_flagged():
    rows, problems = compare([], load_paper_table())
    flagged = {(r.steps, r.task, r.algo) for r in rows if r.flagged("paper")}
    assert flagged == PAPER_OUT_OF_RANGE
    assert not any(r.flagged("our") for r in rows)
    assert {p.where for p in problems if p.kind == "range unknown"} == {
        "sapien/basic_manipulation-uh",
        "sapien/basic_manipulation-ud",
        "sapien/basic_manipulation-hd",
        "sapien/basic_manipulation-uhd",
    }


def test_difference_and_our_flags(tmp_path):
    # drq cheetah-run at 100k: seeds 1100 and 1050 (impossible), paper 723 ± 102
    for seed, value in enumerate((1100.0, 1050.0)):
        write_run(tmp_path, "drq", "dmc/cheetah-run", seed, {0: [0.0], 100000: [value]})
    # rad walker-walk at 100k: seeds 0 and 1000: std 707 is above half the range
    for seed, value in enumerate((0.0, 1000.0)):
        write_run(tmp_path, "rad", "dmc/walker-walk", seed, {0: [0.0], 100000: [value]})
    # a SAPIEN range from our runs also judges the paper's SAPIEN numbers
    write_run(
        tmp_path,
        "smuco",
        "sapien/basic_manipulation-uh",
        0,
        {0: [0.0], 100000: [90.0]},
        return_range=[0, 100],
    )
    rows, problems = compare(load_results(tmp_path).plain, load_paper_table())
    by_key = {(r.steps, r.task, r.algo): r for r in rows}

    drq = by_key[100000, "dmc/cheetah-run", "drq"]
    assert drq.ours_mean == 1075.0 and drq.ours_seeds == 2 and drq.diff == 1075.0 - 723
    assert drq.flagged("our mean") and not drq.flagged("paper")
    rad = by_key[100000, "dmc/walker-walk", "rad"]
    assert rad.flagged("our std") and not rad.flagged("our mean")
    smuco = by_key[100000, "sapien/basic_manipulation-uh", "smuco"]
    assert smuco.paper_mean == 234 and smuco.flagged("paper mean")
    assert by_key[500000, "sapien/basic_manipulation-uh", "drq"].flagged("paper mean")  # 130
    assert by_key[500000, "dmc/cheetah-run", "drq"].ours_mean is None
    assert "range unknown" not in {p.where for p in problems if p.where.endswith("-uh")}

    text = render_markdown(rows)
    assert "| 100000 | dmc/cheetah-run | DrQ | 723 ± 102 | ⚠ 1075 ± 35 | 2 | 352 |" in text
    table = list(csv.DictReader(io.StringIO(render_csv(rows))))
    assert len(table) == len(rows)
    row = next(
        r
        for r in table
        if (r["steps"], r["task"], r["algo"]) == ("100000", "dmc/cheetah-run", "drq")
    )
    assert float(row["diff"]) == 352.0 and "our mean 1075 outside [0, 1000]" in row["flags"]


def test_compare_command_writes_markdown_and_csv(tmp_path, capsys):
    store = tmp_path / "results"
    write_run(store, "smuco", "dmc/cheetah-run", 0, {0: [0.0], 100000: [900.0]})
    code = main(["compare", str(store), "--out", str(tmp_path / "out")])
    assert code == 0
    printed = capsys.readouterr().out
    assert "out of range: 4 of the paper's, 0 of ours" in printed
    assert "out of range: smuco on dmc/cheetah-run at 500000 frames: paper mean 1019" in printed
    assert "⚠ 1019 ± 107" in (tmp_path / "out/compare.md").read_text()
    # the terminal shows the one row with a number of ours, and counts the paper's others
    rows = [line for line in printed.splitlines() if line.startswith("| dmc/")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells == ["dmc/cheetah-run", "SMuCo", "100k", "940 ± 76", "900", "1", "-40"]
    assert "160 entries of the paper's have no number of ours (in compare.md)" in printed
    assert (tmp_path / "out/compare.csv").read_text().startswith("steps,task,algo,paper_mean")
