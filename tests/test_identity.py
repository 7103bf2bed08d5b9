"""When a stored run is the run a command asks for: config.json's format, fields compared one
by one, a new field's default standing in for what old folders lack."""

import json
from dataclasses import dataclass, field

import pytest
from test_loop import FakeAgent, config, rows, run

from harness import store
from harness.config import resolve
from harness.errors import UserError
from harness.runner import expand
from harness.store import identity

TASK = "dmc/cartpole-swingup"
LOOP = {"eval_every_frames": "1000", "eval_episodes": "2", "seed_steps": "100"}
"""test_loop.config() as `harness run` overrides (with --preset debug --frames 4000)."""


def command(out, **more):
    """The runs `harness run --algo drq --task TASK --preset debug --frames 4000 --set ...`
    would train into `out`."""
    return expand(["drq"], [TASK], None, 1, "debug", out, 4000, LOOP | more)


def as_old_code_wrote_it(path):
    """Rewrites config.json as the code before `format`, DrQ's `views` field and the loop's
    `cameras` wrote it."""
    saved = json.loads((path / "config.json").read_text())
    del saved["format"], saved["agent"]["views"], saved["train"]["cameras"], saved["cameras"]
    (path / "config.json").write_text(json.dumps(saved, indent=2) + "\n")


def one_line(err: pytest.ExceptionInfo) -> str:
    (line,) = str(err.value).splitlines()
    return line


def test_a_folder_the_old_code_wrote_is_the_same_run_and_resumes(tmp_path):
    reference = tmp_path / "reference"
    run(config(), reference, FakeAgent())
    assert json.loads((reference / "config.json").read_text())["format"] == store.FORMAT_VERSION

    [stopped] = command(tmp_path / "out")
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(stopped.config, stopped.path, FakeAgent(fail_at=300))  # a checkpoint at 2000 frames
    as_old_code_wrote_it(stopped.path)
    before = (stopped.path / "config.json").read_bytes()

    [again] = command(tmp_path / "out")  # the same command accepts it
    assert again.path == stopped.path
    resumed = FakeAgent()
    assert run(again.config, again.path, resumed) == "done"
    assert resumed.updates == 4000 // 8 - 100  # from the checkpoint, not from frame 0
    assert rows(again.path / "eval.csv") == rows(reference / "eval.csv")
    assert (again.path / "config.json").read_bytes() == before


def test_a_folder_the_old_code_wrote_can_be_extended(tmp_path):
    from harness.runner import extend_budgets

    [old] = expand(["drq"], [TASK], None, 1, "debug", tmp_path, 2000, LOOP)
    run(old.config, old.path, FakeAgent())
    as_old_code_wrote_it(old.path)
    with pytest.raises(UserError, match="budget of 2000 frames, not 4000; add --extend"):
        command(tmp_path)
    runs = expand(["drq"], [TASK], None, 1, "debug", tmp_path, 4000, LOOP, extend=True)
    assert extend_budgets(runs) == runs
    saved = json.loads((old.path / "config.json").read_text())
    assert saved["train"]["frames"] == 4000 and "views" not in saved["agent"]
    assert run(runs[0].config, old.path, FakeAgent()) == "done"
    assert [int(r["frame"]) for r in rows(old.path / "eval.csv")][-1] == 4000


def test_the_new_field_set_off_its_default_is_another_run(tmp_path):
    [old] = command(tmp_path)
    run(old.config, old.path, FakeAgent())
    as_old_code_wrote_it(old.path)
    before = {p.name: p.read_bytes() for p in old.path.iterdir()}
    with pytest.raises(UserError) as err:
        command(tmp_path, views="first")
    line = one_line(err)
    assert "agent.views: 'stack' (not stored: the default) -> 'first'" in line
    assert "another --out" in line and "--extend" in line
    other = resolve("drq", TASK, 0, "debug", 4000, LOOP | {"views": "first"})
    with pytest.raises(UserError, match="agent.views"):  # the loop checks it too
        run(other, old.path, FakeAgent())
    assert {p.name: p.read_bytes() for p in old.path.iterdir()} == before


def test_config_json_records_the_cameras_set_and_rendered():
    """`train.cameras` is the setting (empty: the task table's), `cameras` what was rendered;
    cameras set off the table's are another run, and a camera the model lacks is refused."""
    plain = resolve("drq", "dmc/cheetah-run", 0, "debug")
    two = resolve("drq", "dmc/cheetah-run", 0, "debug", overrides={"cameras": "0,1"})
    saved = json.loads(json.dumps(plain.to_dict()))
    assert (saved["train"]["cameras"], saved["cameras"]) == ([], [0])
    assert two.cameras == (0, 1) and two.to_dict()["cameras"] == [0, 1]
    assert identity.config_differences(saved, two.to_dict(), two.sections) == [
        "train.cameras: [] -> (0, 1)"
    ]
    with pytest.raises(UserError) as err:
        resolve("drq", "dmc/cheetah-run", 0, "debug", overrides={"cameras": "1,2"})
    assert one_line(err) == (
        "--set cameras=1,2: no camera 2; dmc/cheetah-run's model has 2 cameras, valid ids: 0, 1"
    )


def test_a_stored_field_the_code_no_longer_has_is_a_difference_unless_retired(
    tmp_path, monkeypatch
):
    [new] = command(tmp_path)
    new.path.mkdir(parents=True)
    saved = new.config.to_dict()
    saved["agent"]["pad_mode"] = "replicate"
    store.write_json(new.path / "config.json", saved)
    with pytest.raises(UserError) as err:
        command(tmp_path)
    assert "agent.pad_mode: 'replicate' -> (no such field now)" in one_line(err)
    monkeypatch.setitem(identity.RETIRED_FIELDS, "drq.pad_mode", ("replicate",))
    command(tmp_path)  # the value the code now hard-wires: the same run
    saved["agent"]["pad_mode"] = "zeros"
    store.write_json(new.path / "config.json", saved)
    with pytest.raises(UserError, match="agent.pad_mode: 'zeros' -> "):
        command(tmp_path)
    monkeypatch.setitem(identity.RETIRED_FIELDS, "rad.pad_mode", ("zeros",))  # another algo's
    with pytest.raises(UserError, match="agent.pad_mode"):
        command(tmp_path)


@dataclass(frozen=True)
class Knobs:
    lr: float = 1e-3
    """A field that changes results."""
    clip: float = 0.0
    """A field added later; its default is what the code did before."""
    views: tuple[str, ...] = ("front", "side")
    """A tuple: config.json holds it as a list."""
    staging: str = field(default="pinned", metadata={"result": False})
    """How batches reach the device: not a result."""


def differences(stored: dict, now: dict) -> list[str]:
    def as_config(agent):
        return {"algo": "knobs", "task": TASK, "seed": 0, "preset": "debug", "agent": agent}

    return identity.config_differences(as_config(stored), as_config(now), {"agent": Knobs})


def test_fields_compare_one_by_one_with_defaults_and_metadata():
    now = {"lr": 1e-3, "clip": 0.0, "views": ("front", "side"), "staging": "pinned"}
    stored = json.loads(json.dumps(now))
    assert differences(stored, now) == []
    assert differences(stored, now | {"staging": "pageable"}) == []  # not a result
    assert differences({k: v for k, v in stored.items() if k != "staging"}, now) == []
    lacking = {k: v for k, v in stored.items() if k != "clip"}
    assert differences(lacking, now) == []  # missing compares as its default
    assert differences(lacking, now | {"clip": 1.0}) == [
        "agent.clip: 0.0 (not stored: the default) -> 1.0"
    ]
    assert differences(stored, now | {"lr": 3e-4, "views": ("front",)}) == [
        "agent.lr: 0.001 -> 0.0003",
        "agent.views: ['front', 'side'] -> ('front',)",
    ]
    assert differences(stored | {"gone": 1}, now) == ["agent.gone: 1 -> (no such field now)"]
    # Without the dataclass, every key is compared as it is.
    plain = identity.config_differences({"agent": lacking}, {"agent": now})
    assert plain == ["agent.clip: (not stored) -> 0.0"]


def test_a_newer_format_is_refused_in_one_line(tmp_path, cli):
    [new] = command(tmp_path)
    new.path.mkdir(parents=True)
    saved = new.config.to_dict() | {"format": store.FORMAT_VERSION + 1}
    store.write_json(new.path / "config.json", saved)
    before = (new.path / "config.json").read_bytes()
    args = ["run", "--algo", "drq", "--task", TASK, "--preset", "debug", "--frames", "4000"]
    for key, value in LOOP.items():
        args += ["--set", f"{key}={value}"]
    proc = cli(*args, "--out", str(tmp_path), timeout=120)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert f"has format {store.FORMAT_VERSION + 1}" in line and "newer" in line
    assert (new.path / "config.json").read_bytes() == before
    assert sorted(p.name for p in new.path.iterdir()) == ["config.json"]
    assert not (tmp_path / ".harness").exists()
    for bad in ("2", None, True):
        store.write_json(new.path / "config.json", new.config.to_dict() | {"format": bad})
        with pytest.raises(UserError, match="format"):
            command(tmp_path)
