"""Our Table 2: numbers checked against means and standard deviations computed here."""

import csv
import io
import statistics

from synthetic import write_run

from harness.aggregate.cli import main
from harness.aggregate.results import choose_frames, load_results
from harness.aggregate.table import build_tables, render_csv, render_latex, render_markdown

# episode returns per (algo, task, seed) at frame 100; frames 0 and 200 get other values
RETURNS = {
    ("drq", "dmc/cheetah-run"): [[100.0, 120.0], [300.0, 310.0], [200.0, 250.0]],
    ("smuco", "dmc/cheetah-run"): [[400.0, 420.0], [500.0, 460.0], [610.0, 590.0]],
    ("drq", "dmc/walker-walk"): [[700.0, 720.0], [650.0, 640.0], [800.0, 790.0]],
    ("smuco", "dmc/walker-walk"): [[600.0, 640.0], [660.0, 700.0]],
}


def seed_scores(key):
    return [sum(r) / len(r) for r in RETURNS[key]]


def make_store(root):
    for (algo, task), seeds in RETURNS.items():
        for seed, returns in enumerate(seeds):
            evaluations = {0: [1.0, 2.0], 100: returns, 200: [900.0, 900.0]}
            write_run(root, algo, task, seed, evaluations, eval_every=100, frames_total=200)
    return root


def test_cells_match_independent_means_stds_and_bold(tmp_path):
    runs = load_results(make_store(tmp_path)).plain
    (block,), problems = build_tables(runs, [100])
    for algo, task in RETURNS:
        cell = block.cell(algo, task)
        assert abs(cell.mean - statistics.mean(seed_scores((algo, task)))) < 1e-9
        assert abs(cell.std - statistics.stdev(seed_scores((algo, task)))) < 1e-9
    assert block.best == {"dmc/cheetah-run": {"smuco"}, "dmc/walker-walk": {"drq"}}
    assert block.usual_n == 3
    (fewer,) = [p for p in problems if p.kind == "fewer seeds"]
    assert (
        "smuco on dmc/walker-walk" in fewer.where
        and "2 seeds where most cells have 3" in fewer.message
    )

    text = render_markdown([block])
    smuco = seed_scores(("smuco", "dmc/cheetah-run"))
    best = f"**{statistics.mean(smuco):.0f} ± {statistics.stdev(smuco):.0f}**"
    assert f"| dmc/cheetah-run | {block.text('drq', 'dmc/cheetah-run')} | {best} |" in text
    two = seed_scores(("smuco", "dmc/walker-walk"))
    assert f"{statistics.mean(two):.0f} ± {statistics.stdev(two):.0f} (n=2) |" in text
    assert "**" not in text.split("dmc/walker-walk")[1].split("|")[2]


def test_off_grid_and_unreached_frames(tmp_path):
    runs = load_results(make_store(tmp_path)).plain
    blocks, problems = build_tables(runs, [150, 250])
    at_150, at_250 = blocks
    drq = seed_scores(("drq", "dmc/cheetah-run"))
    assert abs(at_150.cell("drq", "dmc/cheetah-run").mean - statistics.mean(drq)) < 1e-9
    assert all(c.n == 0 for c in at_250.cells.values())
    assert at_250.text("drq", "dmc/cheetah-run") == "–"
    lines = [p.line() for p in problems]
    assert any(line.startswith("off grid: 150 frames") and "(at 100)" in line for line in lines)
    assert any(line.startswith("no score: 250 frames") for line in lines)


def test_missing_algo_task_pair_is_reported(tmp_path):
    make_store(tmp_path)
    write_run(tmp_path, "rad", "dmc/cheetah-run", 0, {0: [1.0], 100: [2.0]})
    runs = load_results(tmp_path).plain
    (block,), problems = build_tables(runs, [100])
    assert block.cell("rad", "dmc/walker-walk") is None
    assert block.text("rad", "dmc/walker-walk") == "–"
    assert "missing: rad on dmc/walker-walk: no runs" in [p.line() for p in problems]


def test_ties_are_all_bold(tmp_path):
    for algo in ("drq", "rad"):
        write_run(tmp_path, algo, "dmc/cheetah-run", 0, {0: [5.0], 100: [50.0]})
    (block,), _ = build_tables(load_results(tmp_path).plain, [100])
    assert block.best == {"dmc/cheetah-run": {"drq", "rad"}}


def test_latex_and_csv_renderings(tmp_path):
    runs = load_results(make_store(tmp_path)).plain
    blocks, _ = build_tables(runs, [100])
    latex = render_latex(blocks)
    smuco = seed_scores(("smuco", "dmc/cheetah-run"))
    assert f"\\textbf{{{statistics.mean(smuco):.0f} $\\pm$ {statistics.stdev(smuco):.0f}}}" in latex
    assert "\\begin{tabular}{lrr}" in latex

    rows = list(csv.DictReader(io.StringIO(render_csv(blocks))))
    assert len(rows) == 4
    by_key = {(r["algo"], r["task"]): r for r in rows}
    for key in RETURNS:
        row = by_key[key]
        assert abs(float(row["mean"]) - statistics.mean(seed_scores(key))) < 1e-9
        assert abs(float(row["std"]) - statistics.stdev(seed_scores(key))) < 1e-9
        assert int(row["n_seeds"]) == len(RETURNS[key])
    best = {k for k, r in by_key.items() if r["best"] == "1"}
    assert best == {("drq", "dmc/walker-walk"), ("smuco", "dmc/cheetah-run")}


def test_table_command_writes_each_format(tmp_path, capsys):
    store, out = make_store(tmp_path / "results"), tmp_path / "figs"
    for fmt, ext in (("md", "md"), ("latex", "tex"), ("csv", "csv")):
        code = main(
            ["table", str(store), "--out", str(out), "--frames", "100,0.1k", "--format", fmt]
        )
        assert code == 0
        assert (out / f"table2_ours.{ext}").is_file()
    printed = capsys.readouterr().out
    assert "read 11 runs" in printed and "fewer seeds: smuco on dmc/walker-walk" in printed
    # every cell is on the terminal, in the row of its task, whatever the file's format
    for task in ("dmc/cheetah-run", "dmc/walker-walk"):
        (row,) = {line for line in printed.splitlines() if line.startswith(f"| {task} ")}
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 3
        for algo, cell in zip(("drq", "smuco"), cells[1:]):
            scores = seed_scores((algo, task))
            text = f"{statistics.mean(scores):.0f} ± {statistics.stdev(scores):.0f}"
            assert cell.strip("*").removesuffix(" (n=2)") == text
    assert "## Scores at 100 frames" in (out / "table2_ours.md").read_text()
    assert sorted(p.name for p in out.iterdir()) == [
        "table2_ours.csv",
        "table2_ours.md",
        "table2_ours.tex",
    ]


def short_store(root):
    """Runs that stop at 10k frames (one SMuCo seed at 15k): neither 100k nor 500k is reached."""
    for algo, base in (("drq", 80.0), ("smuco", 90.0)):
        for seed in range(2):
            evaluations = {f: [base + f / 100 + seed] * 2 for f in (0, 5000, 10000)}
            if algo == "smuco" and seed == 1:
                evaluations[15000] = [300.0, 310.0]
            write_run(root, algo, "dmc/cartpole-swingup", seed, evaluations, eval_every=5000)
    return root


def test_short_runs_get_the_last_evaluation_every_run_shares_said_in_the_caption(tmp_path, capsys):
    store = short_store(tmp_path / "results")
    assert main(["table", str(store)]) == 0
    printed = capsys.readouterr().out
    note = (
        "Scores at 10k frames, the last evaluation every run reached; "
        "the paper reports 100k and 500k."
    )
    written = (store / "figures" / "table2_ours.md").read_text()
    assert written.count("## Scores at") == 1 and "## Scores at 10k frames" in written
    assert note in written and note in printed
    # 10k: each algorithm's two seeds (80+100, 81+100 and 90+100, 91+100), no 15k value
    assert "| dmc/cartpole-swingup | 180 ± 1 | **190 ± 1** |" in written
    assert "| dmc/cartpole-swingup |" in printed and "**190 ± 1**" in printed
    assert "no problems found" in printed  # nothing asked for that the runs lack

    # an explicit --frames is kept as given, with its problem lines
    assert main(["table", str(store), "--frames", "100k,15k"]) == 0
    printed = capsys.readouterr().out
    assert "no score: 100000 frames: no run has a score" in printed
    assert "no score: drq on dmc/cartpole-swingup at 15000 frames" in printed
    written = (store / "figures" / "table2_ours.md").read_text()
    assert "## Scores at 100k frames" in written and "## Scores at 15k frames" in written
    assert "the last evaluation every run reached" not in written


def test_default_frames_are_the_papers_where_reached(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, {0: [1.0], 100_000: [5.0]})
    write_run(tmp_path, "rad", "dmc/cheetah-run", 0, {0: [1.0], 50_000: [5.0]})
    choice = choose_frames(load_results(tmp_path).plain)
    assert choice.frames == [100_000]
    assert choice.note == "; the paper also reports 500k, which no run reaches"
    # runs whose evaluation grids share no frame: the shortest run's last evaluation
    runs = load_results(short_store(tmp_path / "short")).plain
    assert choose_frames(runs).frames == [10_000]
    odd = tmp_path / "odd"
    write_run(odd, "drq", "dmc/cheetah-run", 0, {1000: [1.0], 3000: [2.0]})
    write_run(odd, "rad", "dmc/cheetah-run", 0, {2000: [1.0], 4000: [2.0]})
    choice = choose_frames(load_results(odd).plain)
    assert choice.frames == [3000] and "shortest run" in choice.note
