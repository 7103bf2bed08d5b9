"""Bad input: one clear line naming the bad value and the valid choices, exit 2, nothing written."""

import re

import pytest

BASE = ("run", "--preset", "debug", "--no-progress")


@pytest.mark.parametrize(
    "args, expected",
    [
        (("--algo", "ppo", "--task", "dmc/cartpole-swingup"), ["'ppo'", "rad", "drq"]),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-balance"),
            ["'dmc/cartpole-balance'", "dmc/cheetah-run"],
        ),
        (("--algo", "drq", "--suite", "atari"), ["'atari'", "dmc"]),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--preset", "fast"),
            ["'fast'", "paper", "cpu", "debug"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--set", "lrate=1"),
            ["'lrate'", "batch_size"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--set", "batch_size=big"),
            ["batch_size=big", "int"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--set", "batch_size=0"),
            ["batch_size=0", "> 0"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--set", "discount=1.5"),
            ["discount=1.5", "(0, 1]"],
        ),
        (
            ("--algo", "rad", "--task", "dmc/cartpole-swingup", "--set", "augmentation=blur"),
            ["'blur'", "crop"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--frames", "1500"),
            ["frames=1500", "1000"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--set", "action_repeat=3"),
            ["action_repeat=3"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cheetah-run", "--set", "cameras=0,2"),
            ["cameras=0,2", "no camera 2", "2 cameras", "valid ids: 0, 1"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cheetah-run", "--set", "cameras=side"),
            ["cameras=side", "int"],
        ),
        (
            ("--algo", "drq", "--task", "sapien/basic_manipulation-uh", "--set", "cameras=0"),
            ["cameras=0", "(u,h)", "DMC tasks only", "sapien/basic_manipulation-uhd"],
        ),
        (
            ("--algo", "drq", "--task", "dmc/cartpole-swingup", "--device", "tpu"),
            ["'tpu'", "auto", "cpu", "cuda"],
        ),
        (("--algo", "drq", "--task", "dmc/cartpole-swingup", "--seeds", "0"), ["--seeds 0"]),
        (("--algo", "drq"), ["no task", "--task"]),
    ],
)
def test_bad_input_is_one_line(cli, tmp_path, args, expected):
    out = tmp_path / "out"
    proc = cli(*BASE, "--out", str(out), *args, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for text in expected:
        assert text in lines[0], (text, lines[0])
    assert not out.exists()  # nothing was written


def test_list_shows_algorithms_tasks_presets_and_keys(cli):
    proc = cli("list", check=True)
    text = proc.stdout
    for needle in (
        "algorithms: rad, drq",
        "presets: paper, cpu, debug",
        "dmc/cheetah-run",
        "dmc/cartpole-swingup",
        "action_repeat=8",
        "drq config keys:",
        "batch_size = 512",
        "cpu=64",
        "target_augs = 2",
        "rad config keys:",
        "render_size = 100",
        "loop config keys",
        "frames = 500000",
        "smuco readings of the method",
        "drq                          target_encoder=True, critic_crops=2, target_crops=2",
    ):
        assert needle in text, needle
    # every field's docstring is printed under it
    assert "K: shifts of the next observation averaged" in text
    # per-task settings, and those of one preset, with their task
    pisac = cli("list", "--algo", "pisac", check=True).stdout
    assert "pisac per-task settings (every preset):" in pisac
    assert re.search(
        r"dmc/cheetah-run +action_repeat=4, seed_steps=10000, pretrain_updates=10000", pisac
    )
    assert "pisac per-task settings under cpu" in pisac
    assert re.search(
        r"dmc/cartpole-swingup +action_repeat=0, seed_steps=250, pretrain_updates=1000", pisac
    )
    assert re.search(r"dmc/cheetah-run +lr=0.0002", text)  # RAD's
    bad = cli("list", "--algo", "sac")
    assert bad.returncode == 2 and "'sac'" in bad.stderr


def test_an_out_that_is_a_file_is_refused_and_left_as_it_was(cli, tmp_path):
    out = tmp_path / "notes.txt"
    out.write_text("keep me")
    proc = cli(*BASE, "--algo", "rad", "--task", "dmc/cartpole-swingup", "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert f"--out {out}: is a file" in line and "folder" in line
    assert out.read_text() == "keep me"
