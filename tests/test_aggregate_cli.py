"""The subcommands' wiring, defaults, one-line errors, and outputs written atomically."""

import argparse
import subprocess
import sys
from pathlib import Path

import pytest
from synthetic import write_run

from harness.aggregate.cli import FIGURE_CHOICES, main, parse_frames, register
from harness.errors import UserError

ROOT = Path(__file__).resolve().parents[1]


def parser():
    top = argparse.ArgumentParser()
    register(top.add_subparsers(dest="command", required=True))
    return top


@pytest.mark.parametrize("command", ["table", "compare", "plot", "stats", "report"])
def test_each_subcommand_is_registered_with_a_handler_and_out(command):
    args = parser().parse_args([command, "results"])
    assert args.dir == "results" and args.out is None and callable(args.func)


def test_defaults():
    top = parser()
    table = top.parse_args(["table", "r"])
    assert (table.frames, table.format) == (None, "md")
    stats = top.parse_args(["stats", "r"])
    assert (stats.frames, stats.seed, stats.reps, stats.algos) == (None, 0, 2000, "")
    plot = top.parse_args(["plot", "r"])
    assert (plot.figure, plot.seed, plot.reps) == ("4", 0, 2000)
    assert top.parse_args(["report", "r"]).paper.endswith("paper_figures/paper_table2.csv")


def test_every_command_writes_into_the_results_folder_by_default_never_the_checkout(
    tmp_path, capsys, monkeypatch
):
    store = tmp_path / "results"
    for algo, value in (("drq", 200.0), ("smuco", 300.0)):
        for seed in range(2):
            write_run(store, algo, "dmc/cheetah-run", seed, {0: [1.0], 10: [value + seed]})
    monkeypatch.chdir(ROOT)  # where the old default, a relative paper_figures/, wrote
    checkout_before = sorted(p.name for p in (ROOT / "paper_figures").iterdir())
    few = ["--reps", "5"]
    for argv in (["table"], ["compare"], ["plot", *few], ["stats", *few], ["report", *few]):
        assert main([argv[0], str(store), *argv[1:]]) == 0
    assert sorted(p.name for p in (ROOT / "paper_figures").iterdir()) == checkout_before
    figures = store / "figures"
    written = {p.name for p in figures.iterdir()}
    assert {"table2_ours.md", "compare.md", "compare.csv", "figure4.png", "figure4.pdf"} <= written
    assert {"stats.csv", "stats_aggregates.png", "report.html"} <= written
    wrote = [line for line in capsys.readouterr().out.splitlines() if line.startswith("wrote ")]
    assert wrote and all(line.startswith(f"wrote {figures}/") for line in wrote)
    # the figures folder holds no run: reading the store again finds the same four runs
    assert main(["table", str(store)]) == 0
    assert "read 4 runs" in capsys.readouterr().out


def test_figure_choices_are_the_drawable_figures_and_registering_stays_light():
    from harness.aggregate.plots import FIGURES

    assert FIGURE_CHOICES == (*FIGURES, "all")
    code = "import sys, harness.aggregate.cli; print('rliable' in sys.modules)"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert loaded.stdout.strip() == "False"


def test_frame_counts_parse_with_suffixes():
    assert parse_frames("100000, 500k,1.5M,0") == [100000, 500000, 1500000, 0]
    with pytest.raises(UserError, match="'12x' is not a frame count"):
        parse_frames("100k,12x")


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["table", "{store}", "--frames", "1e"], "'1e'"),
        (["table", "{missing}"], "does not exist"),
        (["stats", "{store}", "--frames", "10,20"], "one frame count"),
        (["stats", "{store}", "--reps", "0"], "--reps 0"),
        (["compare", "{store}", "--paper", "{missing}"], "paper table"),
    ],
)
def test_bad_input_is_one_line_and_exit_2_and_keeps_old_outputs(tmp_path, capsys, argv, named):
    store, out = tmp_path / "results", tmp_path / "out"
    write_run(store, "drq", "dmc/cheetah-run", 0, {0: [1.0], 10: [2.0]})
    out.mkdir()
    (out / "table2_ours.md").write_text("earlier table")
    values = {"store": str(store), "missing": str(tmp_path / "nowhere")}
    code = main([a.format(**values) for a in argv] + ["--out", str(out)])
    assert code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("error: ") and named in line
    assert [p.name for p in out.iterdir()] == ["table2_ours.md"]
    assert (out / "table2_ours.md").read_text() == "earlier table"


def test_outputs_replace_earlier_ones_without_temporary_files(tmp_path):
    store, out = tmp_path / "results", tmp_path / "out"
    write_run(store, "drq", "dmc/cheetah-run", 0, {0: [1.0], 10: [2.0]})
    out.mkdir()
    (out / "table2_ours.md").write_text("earlier table")
    assert main(["table", str(store), "--frames", "10", "--out", str(out)]) == 0
    assert [p.name for p in out.iterdir()] == ["table2_ours.md"]
    assert "| dmc/cheetah-run | **2** |" in (out / "table2_ours.md").read_text()
    assert (out / "table2_ours.md").stat().st_mode & 0o044


@pytest.mark.parametrize("command", ["table", "compare", "plot", "stats", "report"])
def test_an_out_that_names_a_file_is_refused_before_anything_is_written(tmp_path, capsys, command):
    store = tmp_path / "results"
    write_run(store, "drq", "dmc/cheetah-run", 0, {0: [1.0], 10: [2.0]})
    existing = tmp_path / "notes.txt"
    existing.write_text("keep me")
    for out, named in ((tmp_path / "table.md", "names a file"), (existing, "is a file")):
        assert main([command, str(store), "--out", str(out)]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith(f"error: --out {out}: {named}") and "folder" in line
    assert not (tmp_path / "table.md").exists() and existing.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "results"]
