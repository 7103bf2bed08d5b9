"""The pieces of SMuCo's cheap diagnostics (experiments/smuco_diagnostics.py) and of its update
benchmark (benchmarks/smuco_update.py): values on hand-built cases, and one tiny real run."""

import math
import re
import sys

import numpy as np
import pytest
import torch

from algorithms.smuco import READINGS, SMuCoAgent, SMuCoConfig
from harness.config import resolve
from tests.conftest import ROOT, load_script


@pytest.fixture(scope="module")
def diag():
    sys.path.insert(0, str(ROOT / "experiments"))
    return load_script("experiments/smuco_diagnostics.py")


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/smuco_update.py")


def test_returns_discount_to_the_episodes_end(diag):
    out = diag.returns(np.array([1.0, 0.0, 2.0], dtype=np.float32), 0.5)
    np.testing.assert_allclose(out, [1.0 + 0.25 * 2.0, 1.0, 2.0])


def test_stacked_repeats_the_first_frame_and_keeps_time_order(diag):
    frames = np.arange(4, dtype=np.uint8)[:, None, None, None, None] * np.ones(
        (4, 1, 3, 2, 2), np.uint8
    )
    obs = diag.stacked(frames, 3)  # 3 steps, (cams, 3 * 3, 2, 2)
    assert obs.shape == (3, 1, 9, 2, 2)
    firsts = obs[:, 0, ::3, 0, 0]  # the red channel of each stacked frame
    np.testing.assert_array_equal(firsts, [[0, 0, 0], [0, 0, 1], [0, 1, 2]])


def test_drift_is_the_move_in_units_of_the_spread(diag):
    z = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])  # spread: sqrt(mean ||z - mean||^2) = 1
    assert diag.drift(z + torch.tensor([0.0, 0.5]), z) == pytest.approx(0.5)
    assert math.isnan(diag.drift(z, None))


def test_ridge_read_out_finds_a_linear_target_and_not_noise(diag):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 5))
    groups = np.repeat(np.arange(3), 100)
    assert diag.ridge_r2(x, x[:, :2] @ np.array([[1.0], [-2.0]]), groups, 1e-6) > 0.99
    assert diag.ridge_r2(x, rng.normal(size=(300, 1)), groups) < 0.05


def test_offsets_read_out_reads_a_representation_made_of_the_offsets(diag, monkeypatch):
    """An encoder whose z is the crop's top-left pixel value: on images whose pixel (y, x) is
    10 y + x, that is the offset itself, read back at R^2 ~ 1."""
    cfg = resolve("smuco", "dmc/cartpole-swingup", 0, "debug").agent
    agent = SMuCoAgent(cfg, (1, 9, cfg.render_size, cfg.render_size), 1, torch.device("cpu"))
    grid = np.add.outer(10 * np.arange(cfg.render_size), np.arange(cfg.render_size))
    obs = np.broadcast_to(grid, (60, 1, 9, cfg.render_size, cfg.render_size)).astype(np.uint8)

    def posterior(views, encoders=None):
        corner = views[:, :, 0, 0, 0]  # (N, V): 10 top + left of each view
        tops, lefts = corner // 10, corner % 10
        return type("P", (), {"mean": torch.cat([tops, lefts], 1)})

    monkeypatch.setattr(agent.model, "posterior", posterior)
    assert diag.offsets_r2(agent, obs, np.repeat(np.arange(3), 20), 0) > 0.99


@pytest.mark.parametrize("name", list(READINGS))
def test_the_benchmarks_image_count_is_what_an_update_encodes(bench, name):
    cfg = SMuCoConfig(
        **READINGS[name], render_size=20, view_size=16, num_views=2, seq_len=2, batch_size=4,
        latent_dim=8, encoder_fc_dim=32, num_filters=8, hidden_dim=32, prior_hidden_dim=32,
    )  # fmt: skip
    count = bench.images(cfg)
    agent = SMuCoAgent(cfg, (1, 9, 20, 20), 1, torch.device("cpu"))
    seen = {"grad": 0, "forward": 0}

    def hook(module, args, out):
        seen["grad" if torch.is_grad_enabled() else "forward"] += args[0].shape[0]

    for encoders in (agent.model.encoders, agent.target_encoders or []):
        for enc in encoders:
            enc.register_forward_hook(hook)
    agent.update(bench.make_replay(20, 3, 8), 1)
    v = cfg.num_views
    assert seen == {"grad": count["encoded"], "forward": count["forward"]}
    assert count["decoded"] == cfg.batch_size * cfg.seq_len * v


def test_diagnostics_run_end_to_end_on_real_frames(diag, tmp_path, capsys, monkeypatch):
    replay = tmp_path / "eps.npz"
    argv = ["smuco_diagnostics.py", "--readings", "default,drq", "--updates", "4", "--every", "2",
            "--episodes", "3", "--held-out", "2", "--replay", str(replay),
            "--set", "batch_size=4", "--set", "render_size=20", "--set", "view_size=16"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    diag.main()
    out = capsys.readouterr().out.splitlines()
    rows = [r for r in out if r.startswith("| default") or r.startswith("| drq")]
    # the bound on corr(Q, MC): the return cut at the episode's end falls with the step
    (clock,) = [r for r in out if r.startswith("held-out MC return")]
    by_step = float(clock.split("step index ")[1].split(",")[0])
    assert -1.0 <= by_step < 0.0
    assert [r.split("|")[2].strip() for r in rows] == ["0", "2", "4"] * 2
    drq_last = rows[-1].split("|")
    assert drq_last[5].strip() != "nan"  # the target encoders' drift is measured
    assert replay.exists() and np.load(replay)["frames"].shape[:2] == (3, 126)


def test_preset_update_timer_resolves_the_preset_and_reports_three_times(capsys, monkeypatch):
    timer = load_script("benchmarks/smuco_preset_update.py")
    argv = ["smuco_preset_update.py", "--preset", "debug", "--set", "reading=drq", "--updates", "3",
            "--label", "here"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    timer.main()
    line = capsys.readouterr().out.strip()
    assert line.startswith("here: debug preset update, mean ") and line.endswith(
        "over 3, 1 thread(s)"
    )
    mean, median, fastest = (float(x) for x in re.findall(r"(\d+\.\d+) s", line))
    assert 0 < fastest <= median and fastest <= mean
