"""Figure 4 and the ablation figures: their panels, series, bands and files."""

import numpy as np
import pytest
from synthetic import SMUCO_DEFAULTS, write_run

from harness.aggregate.cli import main
from harness.aggregate.plots import ablation_figure, figure4
from harness.aggregate.results import load_results

FRAMES = (0, 100, 200)


def evaluations(base, seed):
    return {f: [base + f + 10.0 * seed, base + f + 10.0 * seed + 4.0] for f in FRAMES}


def lines_by_label(ax):
    return {line.get_label(): line for line in ax.get_lines()}


def test_figure4_panels_series_and_bands(tmp_path):
    for seed in range(3):
        write_run(tmp_path, "drq", "dmc/cheetah-run", seed, evaluations(100.0, seed))
        write_run(tmp_path, "smuco", "dmc/cheetah-run", seed, evaluations(300.0, seed))
        write_run(tmp_path, "smuco", "dmc/walker-walk", seed, evaluations(500.0, seed))
    write_run(tmp_path, "smuco", "dmc/walker-walk", 9, evaluations(0.0, 0), variant="T=5")
    fig, problems = figure4(load_results(tmp_path).plain, seed=0, reps=200)
    assert [ax.get_title() for ax in fig.axes] == ["dmc/cheetah-run", "dmc/walker-walk"]
    cheetah, walker = fig.axes
    assert set(lines_by_label(cheetah)) == {"DrQ", "SMuCo"}
    assert set(lines_by_label(walker)) == {"SMuCo"}
    assert len(cheetah.collections) == 2 and len(walker.collections) == 1
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["DrQ", "SMuCo"]

    line = lines_by_label(cheetah)["DrQ"]
    expected = [np.mean([100.0 + f + 10.0 * s + 2.0 for s in range(3)]) for f in FRAMES]
    assert list(line.get_xdata()) == list(FRAMES)
    assert np.allclose(line.get_ydata(), expected)
    band = cheetah.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() >= min(expected) - 10.0 - 1e-9 and band.max() <= max(expected) + 10.0 + 1e-9
    assert problems == []


def test_curves_of_runs_of_different_lengths_say_so(tmp_path):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, evaluations(100.0, 0))
    short = {f: v for f, v in evaluations(100.0, 1).items() if f <= 100}
    write_run(tmp_path, "drq", "dmc/cheetah-run", 1, short, state="running", frames_total=200)
    fig, problems = figure4(load_results(tmp_path).plain, seed=0, reps=50)
    line = lines_by_label(fig.axes[0])["DrQ"]
    assert np.allclose(line.get_ydata(), [107.0, 207.0, 302.0])
    (fewer,) = [p for p in problems if p.kind == "fewer seeds"]
    assert fewer.message == "1-2 seeds per point; fewer at frames 200"
    assert not [p for p in problems if p.kind == "off grid"]


def ablation_store(root):
    settings = [
        ({}, ""),
        ({"use_tc": False}, "use_tc=false"),
        ({"use_rec": False, "use_tc": False}, "ll_only"),
        ({"seq_len": 5}, "seq_len=5"),
        ({"seq_len": 15}, "seq_len=15"),
        ({"view_size": 128}, "view_size=128"),
    ]
    for i, (change, variant) in enumerate(settings):
        for seed in range(2):
            write_run(
                root,
                "smuco",
                "dmc/walker-walk",
                seed,
                evaluations(100.0 * i, seed),
                variant=variant,
                agent={**SMUCO_DEFAULTS, **change},
            )
    return root


def test_ablations_group_by_their_keys_with_other_keys_fixed(tmp_path):
    runs = load_results(ablation_store(tmp_path)).usable
    fig, problems = ablation_figure(runs, "5a", seed=0, reps=50)
    (ax,) = fig.axes
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["LL", "REC+LL", "REC+LL+TC"]
    assert np.allclose(lines_by_label(ax)["REC+LL"].get_ydata()[0], 100.0 + 7.0)
    (other,) = [p for p in problems if p.kind == "other ablation"]
    assert other.message.startswith("6 runs differ from the reference setting")

    fig, _ = ablation_figure(runs, "5b", seed=0, reps=50)
    assert list(lines_by_label(fig.axes[0])) == ["T=5", "T=10", "T=15"]
    fig, _ = ablation_figure(runs, "6e", seed=0, reps=50)
    assert list(lines_by_label(fig.axes[0])) == ["64×64", "128×128"]
    fig, problems = ablation_figure(runs, "6d", seed=0, reps=50)
    assert list(lines_by_label(fig.axes[0])) == ["Random crop"]
    assert any(p.kind == "one setting" for p in problems)


def test_plot_command_writes_png_and_pdf(tmp_path, capsys):
    store, out = ablation_store(tmp_path / "results"), tmp_path / "out"
    assert main(["plot", str(store), "--figure", "5b", "--out", str(out), "--reps", "20"]) == 0
    assert (out / "figure5b.png").read_bytes().startswith(b"\x89PNG")
    assert (out / "figure5b.pdf").read_bytes().startswith(b"%PDF")
    assert main(["plot", str(store), "--figure", "all", "--out", str(out), "--reps", "20"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        f"figure{f}.{x}" for f in ("4", "5a", "5b", "5c", "6d", "6e") for x in ("png", "pdf")
    )
    assert "wrote" in capsys.readouterr().out


def test_ablation_without_walker_runs_is_a_user_error(tmp_path, capsys):
    write_run(tmp_path, "drq", "dmc/cheetah-run", 0, evaluations(0.0, 0))
    assert main(["plot", str(tmp_path), "--figure", "5c", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: figure 5c needs SMuCo runs on dmc/walker-walk; none found"]
    code = main(
        ["plot", str(tmp_path), "--figure", "all", "--out", str(tmp_path / "o"), "--reps", "5"]
    )
    assert code == 0
    assert "not drawn: figure 5c" in capsys.readouterr().out


@pytest.mark.parametrize("figure", ["5a", "5c"])
def test_plain_run_alone_gives_one_series(tmp_path, figure):
    write_run(tmp_path, "smuco", "dmc/walker-walk", 0, evaluations(0.0, 0), agent=SMUCO_DEFAULTS)
    fig, problems = ablation_figure(load_results(tmp_path).usable, figure, seed=0, reps=5)
    assert len(fig.axes[0].get_lines()) == 1
    assert [p.kind for p in problems] == ["one setting"]


def test_figure_6d_names_every_view_generator_and_studies_share_the_ablation_task():
    from algorithms.common.augment import VIEW_GENERATORS
    from harness import studies
    from harness.aggregate import plots

    assert tuple(plots.GENERATORS) == VIEW_GENERATORS  # the aggregation may not import it
    assert {t for s in studies.STUDIES.values() if s.algos == ("smuco",) for t in s.tasks} == {
        plots.ABLATION_TASK
    }


def test_figure4_draws_reference_runs_dashed_and_the_random_band(tmp_path):
    from harness.aggregate.references import Band

    mine, ref = tmp_path / "mine", tmp_path / "ref"
    for seed in range(2):
        write_run(mine, "drq", "dmc/cheetah-run", seed, evaluations(100.0, seed))
        long = {**evaluations(50.0, seed), 300: [900.0, 900.0]}
        write_run(ref, "drq", "dmc/cheetah-run", seed, long)
    write_run(ref, "rad", "dmc/cheetah-run", 0, evaluations(10.0, 0))  # not among mine: not drawn
    band = Band("dmc/cheetah-run", 120.0, 30.0, 20)
    ceiling = Band("dmc/cheetah-run", 800.0, 20.0, 20)
    fig, _ = figure4(
        load_results(mine).plain,
        0,
        50,
        load_results(ref).plain,
        {"dmc/cheetah-run": band},
        {"dmc/cheetah-run": ceiling},
    )
    (ax,) = fig.axes
    lines = lines_by_label(ax)
    assert set(lines) >= {"DrQ", "DrQ (reference)"} and "RAD (reference)" not in lines
    dashed = lines["DrQ (reference)"]
    assert dashed.get_linestyle() == "--" and dashed.get_color() == lines["DrQ"].get_color()
    # up to the last frame of the runs plotted (200), not the reference's 300
    assert list(dashed.get_xdata()) == list(FRAMES)
    assert np.allclose(dashed.get_ydata(), [57.0 + f for f in FRAMES])
    (span,) = [p for p in ax.patches if "random policy" in p.get_label()]
    assert span.get_label() == "random policy (2-episode 95% band)"
    low, high = band.edges(2)
    ys = span.get_path().transformed(span.get_patch_transform()).vertices[:, 1]
    assert np.isclose(ys.min(), low) and np.isclose(ys.max(), high)
    assert "random policy (2-episode 95% band)" in [
        t.get_text() for t in fig.legends[0].get_texts()
    ]
    top = lines["scripted policy (true state)"]
    assert top.get_linestyle() == "-." and list(top.get_ydata()) == [800.0, 800.0]
