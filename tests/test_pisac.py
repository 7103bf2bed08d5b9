"""PI-SAC: the CEB terms against closed forms and a NumPy transcription of the reference's
`CEB.loss`, FRN, the window's alignment, gradient isolation, the EMA copies, the temperature,
and whole runs (debug preset) through the CLI, killed with SIGKILL while pretraining."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import ROOT

import algorithms.pisac as pisac
from algorithms.common.augment import random_shift, symmetric_pad
from algorithms.common.replay import Replay
from harness.config import resolve

TASK = "dmc/cartpole-swingup"


def make_agent(action_dim: int = 1, **changes):
    torch.manual_seed(0)
    cfg = replace(resolve("pisac", TASK, 0, "debug").agent, **changes)
    size = cfg.render_size
    agent = pisac.PISACAgent(
        cfg, (1, 3 * cfg.frame_stack, size, size), action_dim, torch.device("cpu")
    )
    replay = Replay(1000, cfg.frame_stack, 20, action_dim, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(2):
        replay.start_episode(rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8))
        for t in range(20):
            frame = rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8)
            replay.add(rng.uniform(-1, 1, action_dim), rng.uniform(), 1.0, frame, t == 19)
    return agent, replay


# -- the CEB loss


def numpy_ceb_loss(z, mu_e, mu_b0, mu_b1, beta, smoothing):
    """`ceb_task.CEB.loss` (pure contrastive, smooth_mode 'b') transcribed to NumPy, with
    MultivariateNormalDiag(loc, scale_diag=1) densities and CatGen's Categorical."""

    def log_prob(x, loc):
        d = x.shape[-1]
        return -0.5 * np.sum((x - loc) ** 2, axis=-1) - 0.5 * d * np.log(2 * np.pi)

    n = z.shape[0]
    log_ezx_0 = log_prob(z, mu_e)
    log_bzy_0 = log_prob(z, mu_b0)
    i_xz_y_0 = log_ezx_0 - log_bzy_0
    logits = log_prob(z[:, None, :], mu_b0[None, :, :])  # row i: z_i under every b(.|y_j)
    shifted = logits - logits.max(axis=1, keepdims=True)
    log_softmax = shifted - np.log(np.exp(shifted).sum(axis=1, keepdims=True))
    i_yz_0 = log_softmax[np.arange(n), np.arange(n)] + np.log(n)
    loss = beta * i_xz_y_0 - i_yz_0
    loss = loss + smoothing * beta * (log_ezx_0 - log_prob(z, mu_b1))
    return loss.mean()


def test_ceb_loss_equals_a_numpy_transcription_of_the_reference():
    rng = np.random.default_rng(3)
    z, mu_e, mu_b0, mu_b1 = (rng.normal(size=(16, 50)) * s for s in (1.0, 0.8, 1.2, 1.1))
    expected = numpy_ceb_loss(z, mu_e, mu_b0, mu_b1, 0.01, 0.6)
    got, _ = pisac.ceb_loss(
        *(torch.tensor(a, dtype=torch.float64) for a in (z, mu_e, mu_b0, mu_b1)), 0.01, 0.6
    )
    assert abs(got.item() - expected) < 1e-6 * max(1.0, abs(expected))
    got32, _ = pisac.ceb_loss(
        *(torch.tensor(a, dtype=torch.float32) for a in (z, mu_e, mu_b0, mu_b1)), 0.01, 0.6
    )
    assert abs(got32.item() - expected) < 1e-4 * max(1.0, abs(expected))


def test_residual_information_is_half_the_difference_of_squared_distances():
    rng = np.random.default_rng(0)
    z, mu_e, mu_b = (torch.tensor(rng.normal(size=(8, 5))) for _ in range(3))
    _, terms = pisac.ceb_loss(z, mu_e, mu_b, None, 0.01, 0.0)
    closed = 0.5 * ((z - mu_b).pow(2).sum(-1) - (z - mu_e).pow(2).sum(-1))
    assert torch.allclose(terms["i_xz_y"], closed.mean(), atol=1e-12)


def test_contrastive_term_is_log_k_for_separated_rows_and_zero_for_equal_ones():
    k = 8
    mu_b = torch.eye(k, dtype=torch.float64) * 100.0  # rows far apart
    _, terms = pisac.ceb_loss(mu_b.clone(), mu_b, mu_b, None, 0.01, 0.0)
    assert terms["i_yz"].item() == pytest.approx(math.log(k), abs=1e-9)
    same = torch.zeros(k, 4, dtype=torch.float64)
    z = torch.randn(k, 4, dtype=torch.float64)
    _, terms = pisac.ceb_loss(z, same, same, None, 0.01, 0.0)
    assert terms["i_yz"].item() == pytest.approx(0.0, abs=1e-12)


def test_smoothing_adds_its_weighted_residual_term():
    rng = np.random.default_rng(1)
    z, mu_e, mu_b0, mu_b1 = (torch.tensor(rng.normal(size=(6, 3))) for _ in range(4))
    plain, _ = pisac.ceb_loss(z, mu_e, mu_b0, None, 0.5, 0.0)
    smooth, terms = pisac.ceb_loss(z, mu_e, mu_b0, mu_b1, 0.5, 0.6)
    assert (smooth - plain).item() == pytest.approx(
        0.6 * 0.5 * terms["i_xz_y_next"].item(), abs=1e-12
    )


# -- the networks


def test_frn_follows_its_formula():
    torch.manual_seed(0)
    frn = pisac.FRN(4)
    with torch.no_grad():
        for p in (frn.gamma, frn.beta, frn.tau):
            p.copy_(torch.randn_like(p))
    x = torch.randn(3, 4, 5, 6)
    xs, g, b, t = (a.detach().numpy() for a in (x, frn.gamma, frn.beta, frn.tau))
    nu2 = (xs**2).mean(axis=(2, 3), keepdims=True)
    expected = np.maximum(g * xs / np.sqrt(nu2 + 1e-6) + b, t)
    np.testing.assert_allclose(frn(x).detach().numpy(), expected, rtol=1e-5, atol=1e-6)


def test_frn_backward_is_the_formulas_gradient_with_ties_going_to_y():
    torch.manual_seed(0)
    args = [torch.randn(*shape, dtype=torch.float64, requires_grad=True) for shape in
            ((3, 4, 5, 6), (1, 4, 1, 1), (1, 4, 1, 1), (1, 4, 1, 1))]  # fmt: skip
    assert torch.autograd.gradcheck(lambda *a: pisac._FRNFunction.apply(*a, 1e-6), args)
    # A tie: beta = tau and an all-zero image, so y = tau everywhere; TensorFlow's maximum
    # sends the gradient to its first argument, y, hence to beta and none to tau.
    frn = pisac.FRN(2)
    out = frn(torch.zeros(1, 2, 3, 3))
    out.sum().backward()
    assert torch.all(frn.beta.grad == 9) and torch.all(frn.tau.grad == 0)


def test_symmetric_pad_matches_numpy_and_the_shift_keeps_the_size():
    x = torch.arange(2 * 3 * 5 * 5, dtype=torch.float32).reshape(2, 3, 5, 5)
    expected = np.pad(x.numpy(), ((0, 0), (0, 0), (2, 2), (2, 2)), mode="symmetric")
    np.testing.assert_array_equal(symmetric_pad(x, 2).numpy(), expected)
    shifted = random_shift(x, 2, mode="symmetric")
    assert shifted.shape == x.shape
    for img, src in zip(shifted, expected, strict=True):  # each a window of its padded image
        hits = [
            (i, j)
            for i in range(5)
            for j in range(5)
            if np.array_equal(src[:, i : i + 5, j : j + 5], img.numpy())
        ]
        assert hits


def test_the_reference_initialisation():
    agent, _ = make_agent()
    nets = agent.nets
    for module in (nets.e.fc, nets.critic.q1[0], nets.actor.net[0]):
        assert torch.all(module.bias == 0)
        bound = math.sqrt(6.0 / sum(module.weight.shape))  # Glorot-uniform
        assert module.weight.abs().max() <= bound
    last = nets.e_head.net[-1].weight
    std = math.sqrt(1e-4 / last.shape[1]) / 0.87962566103423978
    assert last.abs().max() <= 2 * std + 1e-9
    assert nets.e_head.norm.eps == 1e-3
    assert nets.target_entropy == -0.5
    assert make_agent(action_dim=6)[0].nets.target_entropy == -3.0
    assert nets.alpha.item() == 1.0  # log alpha starts at 0


# -- the window


def test_the_window_aligns_past_and_future_without_sharing_a_frame():
    cfg = replace(resolve("pisac", TASK, 0, "debug").agent, pad=0, batch_size=64)
    s, size = cfg.frame_stack, cfg.render_size
    agent = pisac.PISACAgent(cfg, (1, 3 * s, size, size), 1, torch.device("cpu"))
    replay = Replay(1000, s, 30, 1, seed=0)
    # Frame k of the episode has value k everywhere; action t is t / 100, reward t is t.
    replay.start_episode(np.zeros((1, 3, size, size), np.uint8))
    for t in range(30):
        frame = np.full((1, 3, size, size), t + 1, np.uint8)
        replay.add(np.array([t / 100], np.float32), float(t), 1.0, frame, t == 29)
    w = agent.window(replay)

    def frames(x):  # (B, 3S, H, W) -> the S frame values of each stack
        return x[:, ::3, 0, 0].long()

    t = w["r0"][:, 0].long()  # the window's first step

    def stack(last):  # the frame values of the observation whose newest frame is `last`
        return torch.stack([(last + k).clamp(min=0) for k in range(-s + 1, 1)], 1)

    assert torch.equal(frames(w["x0"]), stack(t))  # o_t: frames t-S+1..t
    assert torch.equal(frames(w["x1"]), stack(t + 1))
    assert torch.equal(frames(w["y0"]), stack(t + s))  # o_{t+S}: frames t+1..t+S
    assert torch.equal(frames(w["y1"]), stack(t + s + 1))
    assert frames(w["x0"]).max(1).values.lt(frames(w["y0"]).min(1).values).all()  # none shared
    steps = t[:, None] + torch.arange(s)
    assert torch.allclose(w["a0"], steps.float() / 100)
    assert torch.equal(w["r0"], steps.float()) and torch.equal(w["r1"], steps.float() + 1)
    assert torch.allclose(w["action"][:, 0], t.float() / 100)
    assert torch.equal(w["reward"][:, 0], t.float())


# -- gradients and updates


def param_ids(*modules):
    return {id(p) for m in modules for p in m.parameters()}


def test_ceb_step_reaches_e_and_both_heads_only():
    agent, replay = make_agent()
    nets = agent.nets
    agent.update_ceb(agent.window(replay))
    for module in (nets.e, nets.e_head, nets.b_head):
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
    for module in (nets.b, nets.e_target, nets.critic, nets.target_critic, nets.actor):
        assert all(p.grad is None for p in module.parameters())
    assert nets.log_alpha.grad is None
    assert {id(p) for g in agent.ceb_opt.param_groups for p in g["params"]} == param_ids(
        nets.e, nets.e_head, nets.b_head
    )


def test_critic_trains_e_and_the_actor_step_adds_nothing_to_them():
    agent, replay = make_agent()
    nets = agent.nets
    seen = {}

    def record(name, opt, modules):
        step = opt.step

        def wrapped(*a, **k):
            seen[name] = [
                None if p.grad is None else p.grad.clone() for m in modules for p in m.parameters()
            ]
            return step(*a, **k)

        opt.step = wrapped

    record("critic", agent.critic_opt, (nets.e, nets.critic))
    record("actor", agent.actor_opt, (nets.e, nets.critic))
    record("actor_self", agent.actor_opt, (nets.actor,))
    agent.update_sac(agent.window(replay))
    assert all(g is not None for g in seen["critic"])  # the critic's gradient reaches e
    for before, after in zip(seen["critic"], seen["actor"], strict=True):
        assert torch.equal(before, after)  # the actor's loss left e and the critic alone
    assert all(g is not None and g.abs().sum() > 0 for g in seen["actor_self"])
    for module in (nets.e_head, nets.b_head, nets.b, nets.e_target, nets.target_critic):
        assert all(p.grad is None for p in module.parameters())
    assert {id(p) for g in agent.critic_opt.param_groups for p in g["params"]} == param_ids(
        nets.e, nets.critic
    )


def test_copies_move_only_by_their_moving_averages(monkeypatch):
    agent, replay = make_agent()
    nets = agent.nets
    calls = []
    original = pisac.soft_update

    def spy(net, target, tau):
        calls.append((net, target, tau))
        original(net, target, tau)

    monkeypatch.setattr(pisac, "soft_update", spy)
    b_before = [p.clone() for p in nets.b.parameters()]
    agent.update(replay, 1)
    cfg = agent.cfg
    assert calls == [
        (nets.e, nets.e_target, cfg.tau),
        (nets.critic, nets.target_critic, cfg.tau),
        (nets.e, nets.b, cfg.ema_tau),
    ]
    for old, new, e in zip(b_before, nets.b.parameters(), nets.e.parameters(), strict=True):
        assert torch.allclose(new, (1 - cfg.ema_tau) * old + cfg.ema_tau * e, atol=1e-7)
    calls.clear()
    agent.pretrain(replay, 0)
    assert calls == [(nets.e, nets.b, cfg.ema_tau)]  # pretraining moves no target critic
    owned = {
        id(p) for opt in agent.optimizers.values() for g in opt.param_groups for p in g["params"]
    }
    assert not owned & param_ids(nets.b, nets.e_target, nets.target_critic)
    assert not any(p.requires_grad for p in [*nets.b.parameters(), *nets.e_target.parameters()])


def test_temperature_loss_is_on_log_alpha_toward_minus_half_the_action_dims():
    agent, replay = make_agent(action_dim=2, init_log_alpha=0.3)
    metrics = {k: float(v) for k, v in agent.update_sac(agent.window(replay)).items()}
    gap = metrics["entropy"] - agent.nets.target_entropy  # -log pi - target, batch mean
    assert agent.nets.target_entropy == -1.0
    assert metrics["alpha_loss"] == pytest.approx(0.3 * gap, rel=1e-5)
    assert agent.nets.log_alpha.grad.item() == pytest.approx(gap, rel=1e-5)


def test_update_and_pretrain_metrics_are_finite_and_features_are_e():
    agent, replay = make_agent()
    metrics = agent.update(replay, 1)
    assert set(metrics) == set(agent.metrics) and all(map(math.isfinite, metrics.values()))
    assert metrics["i_yz"] <= math.log(agent.cfg.batch_size) + 1e-6  # the catgen bound
    pre = agent.pretrain(replay, 0)
    assert set(pre) == {"ceb_loss", "i_xz_y", "i_yz"}
    obs = replay.sample_transitions(4)["obs"]
    assert torch.equal(agent.features(obs), agent.nets.e(torch.as_tensor(obs)[:, 0]))
    action = agent.act(obs[0], sample=False)
    assert action.shape == (1,) and -1 <= action[0] <= 1


def test_presets_and_task_overrides():
    paper = resolve("pisac", TASK, 0, "paper")
    assert (paper.action_repeat, paper.agent.seed_steps, paper.agent.pretrain_updates) == (
        4,
        1000,
        5000,
    )
    cheetah = resolve("pisac", "dmc/cheetah-run", 0, "paper")
    assert (cheetah.action_repeat, cheetah.agent.seed_steps, cheetah.agent.pretrain_updates) == (
        4,
        10000,
        10000,
    )
    finger = resolve("pisac", "dmc/finger-spin", 0, "cpu")
    assert (finger.action_repeat, finger.agent.pretrain_updates) == (2, 0)
    cpu = resolve("pisac", TASK, 0, "cpu")
    assert (cpu.action_repeat, cpu.agent.seed_steps, cpu.agent.pretrain_updates) == (8, 250, 1000)
    assert (cpu.agent.render_size, cpu.agent.num_layers, cpu.agent.batch_size) == (48, 2, 64)
    hopper = resolve("pisac", "dmc/hopper-hop", 0, "paper")  # not in the reference's table
    assert (hopper.agent.seed_steps, hopper.agent.pretrain_updates) == (1000, 0)


# -- whole runs


def eval_rows(run):
    with open(run / "eval.csv") as f:
        return [(int(r["frame"]), int(r["episode"]), r["return"]) for r in csv.DictReader(f)]


def _cli(out, *extra):
    return [sys.executable, "-m", "harness.cli", "run", "--algo", "pisac", "--task", TASK,
            "--preset", "debug", "--seeds", "1", "--threads", "1", "--out", str(out), *extra]  # fmt: skip


SLOW_PRETRAIN = ("--set", "pretrain_updates=400")


def test_a_debug_run_killed_while_pretraining_resumes_exactly(tmp_path):
    from conftest import run_cli

    ref = tmp_path / "ref"
    proc = run_cli("run", "--algo", "pisac", "--task", TASK, "--preset", "debug", "--seeds", "1",
                   "--threads", "1", "--out", str(ref), *SLOW_PRETRAIN, check=True)  # fmt: skip
    assert "1 of 1 runs done, 0 failed" in proc.stdout
    run_ref = ref / "pisac" / "dmc" / "cartpole-swingup" / "seed_0"
    assert [(f, k) for f, k, _ in eval_rows(run_ref)] == [(0, 0), (1000, 0), (2000, 0)]
    with open(run_ref / "train.csv") as f:
        assert next(csv.DictReader(f))["ceb_loss"] != ""

    out = tmp_path / "killed"
    run = out / "pisac" / "dmc" / "cartpole-swingup" / "seed_0"
    env = os.environ | {"MUJOCO_GL": "egl"}
    child = subprocess.Popen(
        _cli(out, *SLOW_PRETRAIN), cwd=ROOT, env=env, stdout=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 240
    while True:
        status = run / "status.json"
        if status.exists():
            try:
                done = json.loads(status.read_text()).get("pretrain_done", 0)
            except json.JSONDecodeError:
                done = 0
            if 0 < done < 400:
                break
        assert time.monotonic() < deadline and child.poll() is None, "never saw it pretraining"
        time.sleep(0.02)
    child.send_signal(signal.SIGKILL)
    child.wait()
    resumed = subprocess.run(_cli(out, *SLOW_PRETRAIN), cwd=ROOT, env=env, capture_output=True)
    assert resumed.returncode == 0, resumed.stderr
    assert eval_rows(run) == eval_rows(run_ref)
