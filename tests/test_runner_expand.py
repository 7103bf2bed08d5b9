"""Expanding sweeps and the paper's studies into runs (no training), and their bad input."""

import dataclasses
import itertools
import json
from pathlib import Path

import pytest

from algorithms import ALGORITHMS
from harness import studies
from harness.errors import UserError
from harness.runner import Run, expand, parse_sweeps
from tasks import SUITES

TASK = "dmc/cartpole-swingup"


def grid(runs):
    return [(r.config.algo, r.config.task, r.config.variant, r.config.seed) for r in runs]


def test_sweep_axes_multiply_into_labelled_folders(tmp_path):
    sweep = parse_sweeps(["batch_size=16,32", "lr=1e-3,3e-4"])
    runs = expand(["drq"], [TASK], None, 2, "debug", tmp_path, sweep=sweep)
    variants = [
        "batch_size=16,lr=0.001",
        "batch_size=16,lr=0.0003",
        "batch_size=32,lr=0.001",
        "batch_size=32,lr=0.0003",
    ]
    assert grid(runs) == [("drq", TASK, v, s) for v in variants for s in (0, 1)]
    run = runs[2]
    assert (
        run.path == tmp_path / "drq@batch_size=16,lr=0.0003" / "dmc" / "cartpole-swingup" / "seed_0"
    )
    assert (run.config.agent.batch_size, run.config.agent.lr) == (16, 3e-4)
    assert run.config.overrides == {"batch_size": 16, "lr": 3e-4}
    assert run.config.to_dict()["variant"] == "batch_size=16,lr=0.0003"


def test_a_point_equal_to_the_plain_config_is_the_plain_run(tmp_path):
    # The debug preset's batch size is 8: that point is the plain run, in the plain folder.
    runs = expand(
        ["drq"], [TASK], None, 1, "debug", tmp_path, sweep=parse_sweeps(["batch_size=8,16"])
    )
    assert [r.config.variant for r in runs] == ["", "batch_size=16"]
    assert runs[0].path == tmp_path / "drq" / "dmc" / "cartpole-swingup" / "seed_0"
    assert runs[0].config.overrides == {}


def test_a_run_spec_rebuilds_the_same_run(tmp_path):
    sweep = parse_sweeps(["augmentation=crop,color_jitter"])
    for run in expand(
        ["rad"], [TASK], None, 1, "debug", tmp_path, None, {"lr": "3e-4"}, sweep=sweep
    ):
        assert Run.from_spec(run.spec()) == dataclasses.replace(run, path=run.path.resolve())


def test_a_run_spec_sent_as_json_rebuilds_the_same_run(tmp_path):
    """The local executor's worker reads the spec as JSON, where tuples are lists."""
    overrides = {"cameras": "0,1", "action_repeat": "100"}
    [run] = expand(["drq"], ["dmc/cheetah-run"], None, 1, "debug", tmp_path, None, overrides)
    rebuilt = Run.from_spec(json.loads(json.dumps(run.spec())))
    assert rebuilt == dataclasses.replace(run, path=run.path.resolve())
    assert rebuilt.config.cameras == (0, 1)


@pytest.mark.parametrize(
    "kwargs, needles",
    [
        ({"sweep": parse_sweeps(["lr=1e-3"]), "overrides": {"lr": "1"}}, ["--set lr", "varies"]),
        ({"sweep": parse_sweeps(["lrate=1,2"])}, ["'lrate'", "batch_size"]),
        ({"sweep": parse_sweeps(["batch_size=8,big"])}, ["batch_size=big", "int"]),
        ({"sweep": parse_sweeps(["batch_size=0"])}, ["sweep point batch_size=0", "> 0"]),
    ],
)
def test_bad_sweeps_name_the_bad_value(tmp_path, kwargs, needles):
    with pytest.raises(UserError) as err:
        expand(["drq"], [TASK], None, 1, "debug", tmp_path, **kwargs)
    for needle in needles:
        assert needle in str(err.value)


@pytest.mark.parametrize("pairs", [["lr"], ["lr="], ["=1,2"], ["lr=1", "lr=2"]])
def test_malformed_sweeps(pairs):
    with pytest.raises(UserError, match="--sweep"):
        parse_sweeps(pairs)


# -- studies


def test_loss_points_are_the_seven_nonempty_subsets():
    points = studies.STUDIES["fig5a"].points
    subsets = {tuple(p[k] for k in studies.LOSS_TERMS) for p in points}
    assert len(points) == 7 and len(subsets) == 7 and (False, False, False) not in subsets
    assert all(set(p) == set(studies.LOSS_TERMS) for p in points)


def test_ablation_points_are_the_papers_grids():
    assert [p["seq_len"] for p in studies.STUDIES["fig5b"].points] == [1, 5, 10, 15, 20]
    assert [p["num_views"] for p in studies.STUDIES["fig5c"].points] == [1, 2, 5, 10, 15, 20]
    assert [p["view_generator"] for p in studies.STUDIES["fig6d"].points] == [
        "crop",
        "grayscale",
        "rotate",
        "color_jitter",
    ]
    sizes = [(p["view_size"], p["render_size"]) for p in studies.STUDIES["fig6e"].points]
    assert sizes == [(32, 38), (64, 76), (128, 152), (256, 304)]
    for name in ("fig5a", "fig5b", "fig5c", "fig6d", "fig6e"):
        study = studies.STUDIES[name]
        assert (study.algos, study.tasks, study.seeds) == (("smuco",), ("dmc/walker-walk",), 5)
    every = [
        p for n in ("fig5a", "fig5b", "fig5c", "fig6d", "fig6e") for p in studies.STUDIES[n].points
    ]
    assert list(studies.STUDIES["ablations"].points) == every


def test_table2_is_every_algorithm_on_every_suite(tmp_path, monkeypatch):
    runs = expand(None, None, None, None, "paper", tmp_path, study="table2")
    tasks = [t for ids in SUITES.values() for t in ids]
    assert grid(runs) == [
        (a, t, "", s) for a, t, s in itertools.product(ALGORITHMS, tasks, range(5))
    ]
    # It grows with the harness: a new algorithm and a new suite join it.
    monkeypatch.setitem(ALGORITHMS, "drq2", ALGORITHMS["drq"])
    monkeypatch.setitem(SUITES, "extra", ("dmc/reacher-easy",))
    grown = expand(None, None, None, 1, "paper", tmp_path, study="table2")
    assert {r.config.algo for r in grown} == {*ALGORITHMS}
    assert {r.config.task for r in grown} == {*tasks, "dmc/reacher-easy"}


def test_a_study_narrowed_by_algo_and_task(tmp_path):
    runs = expand(["drq"], ["dmc/walker-walk"], None, 2, "paper", tmp_path, study="table2")
    assert grid(runs) == [("drq", "dmc/walker-walk", "", 0), ("drq", "dmc/walker-walk", "", 1)]
    with pytest.raises(UserError, match="dmc/cartpole-swingup is not in study table2"):
        expand(["drq"], [TASK], None, 1, "paper", tmp_path, study="table2")


def test_unknown_study(tmp_path):
    with pytest.raises(UserError, match="unknown study 'fig9'; valid studies: table2, fig5a"):
        expand(None, None, None, None, "paper", tmp_path, study="fig9")


def test_ablations_need_smuco(tmp_path, monkeypatch):
    monkeypatch.delitem(ALGORITHMS, "smuco", raising=False)
    with pytest.raises(UserError) as err:
        expand(None, None, None, None, "paper", tmp_path, study="fig5b")
    assert "needs algorithm 'smuco'" in str(err.value) and "does not have yet" in str(err.value)
    assert "\n" not in str(err.value)


def test_ablation_studies_expand_for_real(tmp_path):
    if "smuco" not in ALGORITHMS:  # not yet in this harness: the clear error instead
        with pytest.raises(UserError, match="needs algorithm 'smuco'"):
            expand(None, None, None, None, "paper", tmp_path, study="ablations")
        return
    expected = {
        "fig5a": 7,
        "fig5b": len(studies.SEQ_LENS),
        "fig5c": len(studies.NUM_VIEWS),
        "fig6d": len(studies.VIEW_GENERATORS),
        "fig6e": len(studies.VIEW_SIZES),
    }
    for name, points in expected.items():
        runs = expand(None, None, None, None, "paper", tmp_path, study=name)
        assert len(runs) == 5 * points
        assert {(r.config.algo, r.config.task) for r in runs} == {("smuco", "dmc/walker-walk")}
        # The point with the paper's own settings is the plain run (Table 2's folder).
        assert sum(r.config.variant == "" for r in runs) == 5, name
        for run in runs:
            for pair in filter(None, run.config.variant.split(",")):
                key, value = pair.split("=")
                assert str(getattr(run.config.agent, key)).lower() == value
            assert run.path.parts[-4] == (
                f"smuco@{run.config.variant}" if run.config.variant else "smuco"
            )
    # Figure 6e: every view the default view's share of its render, 256-px views included.
    cfg = ALGORITHMS["smuco"].config()
    sizes = expand(None, None, None, 1, "paper", tmp_path, study="fig6e")
    assert [r.config.agent.view_size for r in sizes] == list(studies.VIEW_SIZES)
    for run in sizes:
        agent = run.config.agent
        assert agent.render_size * cfg.view_size == agent.view_size * cfg.render_size, agent
    seq = expand(None, None, None, 1, "paper", tmp_path, study="fig5b")
    assert [r.config.agent.seq_len for r in seq] == [1, 5, 10, 15, 20]
    assert [r.config.variant for r in seq] == [
        "seq_len=1",
        "seq_len=5",
        "",
        "seq_len=15",
        "seq_len=20",
    ]
    # Figures 5 and 6 together: the five plain points are one run per seed.
    every = expand(None, None, None, 1, "paper", tmp_path, study="ablations")
    assert len(every) == 1 + sum(n - 1 for n in expected.values())
    assert len({r.path for r in every}) == len(every)


def test_study_and_sweep_errors_through_the_cli(cli, tmp_path):
    out = tmp_path / "out"
    for args, needle in [
        (("--study", "fig9"), "valid studies: table2"),
        (("--algo", "drq", "--task", TASK, "--sweep", "batch_size"), "key=value1,value2"),
        (("--algo", "drq", "--task", TASK, "--executor", "local", "--workers", "0"), "--workers 0"),
        (("--task", TASK), "no algorithm given"),
    ]:
        proc = cli("run", "--preset", "debug", "--out", str(out), *args, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert not Path(out).exists()


def test_extend_refuses_a_run_another_process_trains_and_touches_nothing(tmp_path):
    from harness import store
    from harness.runner import extend_budgets

    [old] = expand(["drq"], [TASK], None, 1, "debug", tmp_path, frames=1000)
    old.path.mkdir(parents=True)
    store.write_json(old.path / "config.json", old.config.to_dict())
    before = (old.path / "config.json").read_bytes()
    with pytest.raises(UserError, match="add --extend"):
        expand(["drq"], [TASK], None, 1, "debug", tmp_path, frames=3000)
    runs = expand(["drq"], [TASK], None, 1, "debug", tmp_path, frames=3000, extend=True)
    with store.RunLock(old.path), pytest.raises(UserError, match="being trained by another"):
        extend_budgets(runs)
    assert (old.path / "config.json").read_bytes() == before
    assert extend_budgets(runs) == runs
    saved = store.read_json(old.path / "config.json")
    assert saved["train"]["frames"] == 3000 and saved["extensions"][0]["from_frames"] == 1000
    assert extend_budgets(runs) == []  # already at its budget: nothing more to do


def test_the_validation_study_brings_its_preset_budget_seeds_and_executor(tmp_path):
    """`harness run --study validation --algo A`: cartpole-swingup, cpu preset, 100k frames,
    2 seeds, the local executor; a flag on the command line wins over the study's."""
    from harness.cli import _study_defaults, build_parser

    def parsed(*extra):
        args = build_parser().parse_args(["run", "--study", "validation", "--algo", "rad", *extra])
        _study_defaults(args)
        return args

    args = parsed()
    assert (args.preset, args.frames, args.executor) == ("cpu", 100_000, "local")
    runs = expand(
        args.algo, None, None, None, args.preset, tmp_path, args.frames, study="validation"
    )
    assert grid(runs) == [("rad", TASK, "", 0), ("rad", TASK, "", 1)]
    assert {r.config.train.frames for r in runs} == {100_000}
    assert runs[0].config.agent == expand(["rad"], [TASK], None, 1, "cpu", tmp_path)[0].config.agent
    args = parsed("--preset", "debug", "--frames", "3000", "--executor", "inline")
    assert (args.preset, args.frames, args.executor) == ("debug", 3000, "inline")
    plain = build_parser().parse_args(["run", "--algo", "rad", "--task", TASK])
    _study_defaults(plain)
    assert (plain.preset, plain.frames, plain.executor) == ("paper", None, "inline")
