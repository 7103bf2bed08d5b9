"""SLAC (algorithms/slac): the model's loss against closed forms and a NumPy transcription of
the PyTorch port's `calculate_loss`, gradient isolation, the actor's input and its history,
presets, and a debug run through the command line."""

from __future__ import annotations

import csv
import math
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from algorithms.common.replay import Replay
from algorithms.slac.agent import SLACAgent, actor_input, sac_actor_inputs
from algorithms.slac.model import LatentModel, gaussian_kl, gaussian_log_prob
from harness.config import resolve
from tests.conftest import ROOT, load_script

TASK = "dmc/cartpole-swingup"
SIZE = 64


def make_agent(action_dim: int = 1, **changes) -> SLACAgent:
    torch.manual_seed(0)
    cfg = replace(resolve("slac", TASK, 0, "debug").agent, **changes)
    return SLACAgent(cfg, (1, 3, SIZE, SIZE), action_dim, torch.device("cpu"))


def random_replay(action_dim: int = 1, episodes: int = 2, steps: int = 20) -> Replay:
    replay = Replay(1000, 1, steps, action_dim, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        replay.start_episode(rng.integers(0, 256, (1, 3, SIZE, SIZE), dtype=np.uint8))
        for t in range(steps):
            frame = rng.integers(0, 256, (1, 3, SIZE, SIZE), dtype=np.uint8)
            replay.add(rng.uniform(-1, 1, action_dim), rng.uniform(), 1.0, frame, t == steps - 1)
    return replay


# -- the model's terms against closed forms


def test_gaussian_kl_against_its_closed_form():
    # KL(N(1, 2^2) || N(0, 1)) = (4 + 1 - 1 - ln 4) / 2; KL(N(0, 1) || N(1, 2^2)) =
    # ln 2 + (1 + 1) / 8 - 1/2; equal distributions: 0.
    one, two, zero = torch.tensor([1.0]), torch.tensor([2.0]), torch.tensor([0.0])
    assert gaussian_kl(one, two, zero, one).item() == pytest.approx((4 - math.log(4)) / 2)
    assert gaussian_kl(zero, one, one, two).item() == pytest.approx(math.log(2) + 2 / 8 - 0.5)
    assert gaussian_kl(one, two, one, two).item() == pytest.approx(0.0, abs=1e-7)


def test_a_constant_image_log_likelihood_with_std_sqrt_0_1():
    torch.manual_seed(0)
    model = LatentModel(
        3, 1, depth=4, z1_dim=4, z2_dim=8, hidden_dim=16, decoder_std=math.sqrt(0.1)
    )
    model.double()
    last = model.decoder.net[-2]  # the output layer: zero kernel, bias b, leaky ReLU(b) = b
    nn.init.zeros_(last.weight)
    nn.init.constant_(last.bias, 0.3)
    b, t = 2, 3
    images = torch.full((b, t + 1, 3, SIZE, SIZE), 0.5, dtype=torch.float64)
    actions = torch.zeros(b, t, 1, dtype=torch.float64)
    _, terms = model.loss(images, actions, torch.zeros(b, t, dtype=torch.float64))
    per_pixel = -0.5 * (0.5 - 0.3) ** 2 / 0.1 - 0.5 * math.log(0.1) - 0.5 * math.log(2 * math.pi)
    expected = (t + 1) * 3 * SIZE * SIZE * per_pixel  # summed over time and pixels
    assert terms["image_log_likelihood"].item() == pytest.approx(expected, rel=1e-12)
    assert terms["image_mse"].item() == pytest.approx(0.2**2, rel=1e-12)  # per pixel and channel


# -- the model's loss against a NumPy transcription of the port's `calculate_loss`


def _leaky(x):
    return np.where(x > 0, x, 0.2 * x)


def _gaussian_mlp(module, x):
    w = [
        (m.weight.detach().numpy(), m.bias.detach().numpy())
        for m in module.net
        if isinstance(m, nn.Linear)
    ]
    h = _leaky(x @ w[0][0].T + w[0][1])
    h = _leaky(h @ w[1][0].T + w[1][1])
    mean, std = np.split(h @ w[2][0].T + w[2][1], 2, axis=-1)
    return mean, np.logaddexp(0.0, std) + 1e-5


def port_calculate_loss(model, state, action, reward, done, noise):
    """`LatentModel.calculate_loss` of toshikwa/slac.pytorch (8b9d520) in NumPy, its
    convolutions (encoder, decoder) taken from `model`, the noise given in the order the port
    draws it."""
    feature = model.compressor(torch.from_numpy(state)).detach().numpy()
    noise = list(noise)
    # sample_posterior
    z1_mean, z1_std = _gaussian_mlp(model.z1_first_posterior, feature[:, 0])
    z1 = z1_mean + noise.pop(0) * z1_std
    z2_mean, z2_std = _gaussian_mlp(model.z2_first, z1)
    z2 = z2_mean + noise.pop(0) * z2_std
    means, stds, z1s, z2s = [z1_mean], [z1_std], [z1], [z2]
    for t in range(1, action.shape[1] + 1):
        z1_mean, z1_std = _gaussian_mlp(
            model.z1_posterior, np.concatenate([feature[:, t], z2, action[:, t - 1]], 1)
        )
        z1 = z1_mean + noise.pop(0) * z1_std
        z2_mean, z2_std = _gaussian_mlp(
            model.z2_next, np.concatenate([z1, z2, action[:, t - 1]], 1)
        )
        z2 = z2_mean + noise.pop(0) * z2_std
        means.append(z1_mean), stds.append(z1_std), z1s.append(z1), z2s.append(z2)
    z1_mean_post, z1_std_post = np.stack(means, 1), np.stack(stds, 1)
    z1_, z2_ = np.stack(z1s, 1), np.stack(z2s, 1)
    # sample_prior
    pri_mean, pri_std = _gaussian_mlp(
        model.z1_prior, np.concatenate([z2_[:, : action.shape[1]], action], -1)
    )
    b = state.shape[0]
    pri_mean = np.concatenate([np.zeros((b, 1, z1_.shape[-1])), pri_mean], 1)
    pri_std = np.concatenate([np.ones((b, 1, z1_.shape[-1])), pri_std], 1)
    var_ratio = (z1_std_post / pri_std) ** 2
    t1 = ((z1_mean_post - pri_mean) / pri_std) ** 2
    loss_kld = (0.5 * (var_ratio + t1 - 1 - np.log(var_ratio))).mean(0).sum()
    z_ = np.concatenate([z1_, z2_], -1)
    state_mean = model.decoder(torch.from_numpy(z_)).detach().numpy()
    state_std = np.full_like(state_mean, np.sqrt(0.1))
    state_noise = (state - state_mean) / (state_std + 1e-8)
    ll = -0.5 * state_noise**2 - np.log(state_std) - 0.5 * np.log(2 * np.pi)
    loss_image = -ll.mean(0).sum()
    x = np.concatenate([z_[:, :-1], action, z_[:, 1:]], -1)
    r_mean, r_std = _gaussian_mlp(model.reward, x)
    r_noise = (reward - r_mean) / (r_std + 1e-8)
    r_ll = -0.5 * r_noise**2 - np.log(r_std) - 0.5 * np.log(2 * np.pi)
    loss_reward = -(r_ll * (1 - done)).mean(0).sum()
    return loss_kld, loss_image, loss_reward


def test_model_loss_equals_a_numpy_transcription_of_the_ports_calculate_loss():
    torch.manual_seed(0)
    model = LatentModel(
        3, 2, depth=4, z1_dim=4, z2_dim=8, hidden_dim=16, decoder_std=math.sqrt(0.1)
    )
    model.double()
    rng = np.random.default_rng(1)
    b, t = 3, 4
    state = rng.uniform(0, 1, (b, t + 1, 3, SIZE, SIZE))
    action = rng.uniform(-1, 1, (b, t, 2))
    reward = rng.uniform(0, 1, (b, t, 1))
    done = np.zeros((b, t, 1))
    done[1, -1] = 1.0  # the port masks the reward of a terminal step

    torch.manual_seed(7)
    loss, terms = model.loss(
        torch.from_numpy(state),
        torch.from_numpy(action),
        torch.from_numpy(reward[..., 0]),
        reward_mask=torch.from_numpy(1 - done[..., 0]),
    )
    torch.manual_seed(7)  # the same draws, in the port's order: z1_0, z2_0, z1_1, z2_1, ...
    noise = [torch.randn(b, d, dtype=torch.float64).numpy() for _ in range(t + 1) for d in (4, 8)]
    kld, image, rew = port_calculate_loss(model, state, action, reward, done, noise)
    assert terms["kl"].item() == pytest.approx(kld, rel=1e-6)
    assert -terms["image_log_likelihood"].item() == pytest.approx(image, rel=1e-6)
    assert -terms["reward_log_likelihood"].item() == pytest.approx(rew, rel=1e-6)
    assert loss.item() == pytest.approx(kld + image + rew, rel=1e-6)


def test_the_kl_warmup_weighs_only_pretrainings_first_updates():
    agent = make_agent(pretrain_updates=5, kl_warmup_updates=4)
    assert [agent.kl_weight(i) for i in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert make_agent().kl_weight(0) == 1.0  # no warm-up: Eq. 7's weight from the start
    replay = random_replay()
    torch.manual_seed(3)
    rng = replay.rng.bit_generator.state
    terms = agent.pretrain(replay, 1)  # weight 0.5; the loss is taken before the step
    loss = 0.5 * terms["kl"] - terms["image_log_likelihood"] - terms["reward_log_likelihood"]
    assert terms["model_loss"].item() == pytest.approx(loss.item(), rel=1e-6)
    assert terms["kl"].item() > 0
    replay.rng.bit_generator.state = rng
    full = make_agent(pretrain_updates=5, kl_warmup_updates=4)
    torch.manual_seed(3)
    terms_full = full.pretrain(replay, 3)  # the same weights and windows at weight 1
    assert terms_full["kl"].item() == pytest.approx(terms["kl"].item(), rel=1e-6)
    assert terms_full["model_loss"].item() == pytest.approx(
        (terms_full["kl"] - terms_full["image_log_likelihood"]
         - terms_full["reward_log_likelihood"]).item(), rel=1e-6
    )  # fmt: skip


def test_the_model_lr_warms_up_over_pretrainings_first_updates():
    agent = make_agent(pretrain_updates=5, model_lr_warmup_updates=4)
    lr = agent.cfg.model_lr
    assert [agent.model_lr(i) for i in range(6)] == pytest.approx(
        [lr / 4, lr / 2, 3 * lr / 4, lr, lr, lr]
    )
    assert make_agent().model_lr(0) == lr  # no warm-up: the reference's lr from the start
    replay = random_replay()
    for i in range(5):
        agent.pretrain(replay, i)
        # the update just taken used the warm-up's lr; the online updates keep the last one
        assert agent.model_opt.param_groups[0]["lr"] == pytest.approx(agent.model_lr(i))
    before = [p.detach().clone() for p in agent.nets.model.parameters()]
    agent.update(replay, 5)
    assert agent.model_opt.param_groups[0]["lr"] == lr
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.nets.model.parameters()))
    # the other optimizers are untouched by the model's schedule
    assert all(g["lr"] == agent.cfg.lr for g in agent.critic_opt.param_groups)


def test_online_model_lr_takes_over_from_pretrainings_rate_at_the_first_online_update():
    agent = make_agent(pretrain_updates=3, model_lr=1e-3, online_model_lr=1e-4)
    replay = random_replay()
    for i in range(3):
        agent.pretrain(replay, i)
        assert agent.model_opt.param_groups[0]["lr"] == 1e-3
    before = [p.detach().clone() for p in agent.nets.model.parameters()]
    agent.update(replay, 3)
    assert agent.model_opt.param_groups[0]["lr"] == 1e-4
    # Adam's first steps move a weight by about its lr: the online step is the slower one
    moved = max((a - b).abs().max().item() for a, b in zip(agent.nets.model.parameters(), before))
    assert 0 < moved < 2e-4
    assert all(g["lr"] == agent.cfg.lr for g in agent.critic_opt.param_groups)
    with pytest.raises(ValueError, match=r"online_model_lr=0\.0 must be > 0"):
        make_agent(online_model_lr=0.0)


def test_further_sac_updates_of_a_step_leave_the_model_alone():
    agent = make_agent(sac_updates_per_step=3)
    replay = random_replay()
    metrics = agent.update(replay, 1)
    assert set(metrics) == set(agent.metrics)

    def steps(opt):
        return {int(s["step"]) for s in opt.state.values()}

    # one model step, three of the critic, the actor and the temperature
    assert steps(agent.model_opt) == {1}
    assert steps(agent.critic_opt) == steps(agent.actor_opt) == steps(agent.alpha_opt) == {3}
    # a further update draws its own batch and keeps the model's weights where they were
    one = make_agent(sac_updates_per_step=1)
    one.update(random_replay(), 1)
    model = one.nets.model.state_dict()
    assert all(torch.equal(v, agent.nets.model.state_dict()[k]) for k, v in model.items())
    assert not torch.equal(
        one.nets.critic.state_dict()["q1.0.weight"], agent.nets.critic.state_dict()["q1.0.weight"]
    )


# -- gradients


def grads(module: nn.Module) -> list[torch.Tensor | None]:
    return [p.grad for p in module.parameters()]


@pytest.mark.parametrize(
    "loss, owner",
    [
        ("model_loss", "model"),
        ("critic_loss", "critic"),
        ("actor_loss", "actor"),
        ("alpha_loss", "log_alpha"),
    ],
)
@pytest.mark.parametrize("critic_input", ["latent", "latent_history"])
def test_each_loss_reaches_only_its_own_parameters(loss, owner, critic_input):
    agent = make_agent(action_dim=2, critic_input=critic_input)
    replay = random_replay(action_dim=2)
    out = agent.losses(agent.window(replay, agent.cfg.batch_size))
    nets = agent.nets
    for p in nets.parameters():
        p.grad = None
    out[loss].backward()
    parts = {"model": nets.model, "critic": nets.critic, "actor": nets.actor}
    for name, module in parts.items():
        got = grads(module)
        if name == owner:
            assert all(g is not None for g in got) and any(g.abs().sum() > 0 for g in got)
        else:
            assert all(g is None for g in got), f"{loss} reached the {name}"
    assert all(g is None for g in grads(nets.target_critic))
    assert (nets.log_alpha.grad is not None) == (owner == "log_alpha")


def test_an_update_moves_every_network_and_the_target_by_tau():
    agent = make_agent()
    replay = random_replay()
    before = {k: v.clone() for k, v in agent.nets.state_dict().items()}
    metrics = agent.update(replay, 1)
    assert set(metrics) == set(agent.metrics) and all(map(math.isfinite, metrics.values()))
    after = agent.nets.state_dict()
    for prefix in ("model.", "critic.", "actor.", "log_alpha"):
        assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith(prefix))
    tau = agent.cfg.tau
    for k in after:
        if k.startswith("target_critic."):
            online = after["critic." + k.removeprefix("target_critic.")]
            expected = before[k] + tau * (online - before[k])
            assert torch.allclose(after[k], expected, atol=1e-7)
    pre = agent.pretrain(replay, 0)
    assert set(pre) == {
        "model_loss",
        "kl",
        "image_log_likelihood",
        "reward_log_likelihood",
        "image_mse",
    }


@pytest.mark.parametrize("pretrain_batch, windows", [(None, 4), (6, 6)])
def test_a_model_only_update_samples_its_own_batch_of_windows(pretrain_batch, windows):
    agent = make_agent(pretrain_batch_size=pretrain_batch)  # debug: model batch 4, SAC 8
    replay = random_replay()
    seen = []
    sample = replay.sample_sequences
    replay.sample_sequences = lambda n, *a, **k: seen.append(n) or sample(n, *a, **k)
    agent.pretrain(replay, 0)
    agent.update(replay, 0)
    assert seen == [windows, agent.cfg.batch_size]  # online: the SAC batch, the model's first 4


@pytest.mark.parametrize("critic_input", ["latent", "latent_history"])
def test_the_critic_reads_the_filters_last_two_samples_and_the_last_transition(critic_input):
    agent = make_agent(critic_input=critic_input)
    replay = random_replay()
    w = agent.window(replay, agent.cfg.batch_size)
    seen = {}
    critic, target = agent.nets.critic, agent.nets.target_critic
    for name, net in (("online", critic), ("target", target)):
        forward = net.forward

        def spy(z, a, name=name, forward=forward):
            seen.setdefault(name, (z.clone(), a.clone()))
            return forward(z, a)

        net.forward = spy
    agent.losses(w)
    z, a = seen["online"]
    cfg = agent.cfg
    latent = cfg.z1_dim + cfg.z2_dim
    assert torch.equal(a, w["action"][:, -1])
    if critic_input == "latent":
        assert z.shape == (cfg.batch_size, latent)
        return
    # the ablation: z_T-1 with the history the actor acted on, z_T with the next one
    with torch.no_grad():
        feats = agent.nets.model.compressor(w["images"])
    h, next_h = sac_actor_inputs(feats, w["action"])
    assert z.shape == (cfg.batch_size, latent + h.shape[1])
    assert torch.allclose(z[:, latent:], h, atol=1e-6)
    assert torch.allclose(seen["target"][0][:, latent:], next_h, atol=1e-6)


# -- the actor's input and the history it acts on


def test_actor_input_layout_is_frames_then_actions():
    f = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 3, 4)  # (B, T, F)
    a = -torch.arange(2 * 2 * 5, dtype=torch.float32).reshape(2, 2, 5) - 1  # (B, T - 1, A)
    h = actor_input(f, a)
    assert h.shape == (2, 3 * 4 + 2 * 5)
    assert torch.equal(h[:, :12], f.reshape(2, 12)) and torch.equal(h[:, 12:], a.reshape(2, 10))
    now, nxt = sac_actor_inputs(
        torch.arange(2 * 4 * 4.0).reshape(2, 4, 4), a.repeat(1, 2, 1)[:, :3]
    )
    assert now.shape == nxt.shape == (2, 3 * 4 + 2 * 5)
    assert torch.equal(nxt[:, :4], now[:, 4:8])  # shifted by one frame


def test_the_act_time_history_equals_the_training_window_on_a_stored_episode():
    agent = make_agent(action_dim=2)
    t_len = agent.cfg.sequence_length
    rng = np.random.default_rng(3)
    steps = 12
    replay = Replay(1000, 1, steps, 2, seed=0)
    obs = rng.integers(0, 256, (1, 3, SIZE, SIZE), dtype=np.uint8)
    replay.start_episode(obs)
    inputs, prev = [], None
    for t in range(steps):
        action = agent.act(obs, sample=True, first=t == 0, prev_action=prev)
        inputs.append(agent.history_input())
        frames, actions = agent.history()
        if t == 2:  # before T frames: the first frame repeated, zero actions
            ep = replay.episodes[0]
            assert all(np.array_equal(f, ep.frames[0]) for f in frames[: t_len - 2])
            assert np.array_equal(frames[-1], obs) and np.array_equal(frames[-2], ep.frames[1])
            assert np.all(actions[: t_len - 3] == 0) and np.array_equal(actions[-1], prev)
        obs = rng.integers(0, 256, (1, 3, SIZE, SIZE), dtype=np.uint8)
        replay.add(action, 0.0, 1.0, obs, t == steps - 1)
        prev = action
    ep = replay.episodes[0]
    # At step t >= T - 1 the agent acted on x_t-T+1..x_t and the actions between them: the
    # training window starting at s = t - T + 1 gives the same input, and its next input is
    # step t + 1's.
    s = 2
    window_frames = torch.as_tensor(ep.frames[s : s + t_len + 1]).float() / 255.0
    with torch.no_grad():
        feats = agent.nets.model.compressor(window_frames[:, 0])[None]
    now, nxt = sac_actor_inputs(feats, torch.as_tensor(ep.action[s : s + t_len])[None])
    assert torch.allclose(now, inputs[s + t_len - 1], atol=1e-6)
    assert torch.allclose(nxt, inputs[s + t_len], atol=1e-6)


def test_act_refuses_a_history_it_was_never_given():
    agent = make_agent()
    obs = np.zeros((1, 3, SIZE, SIZE), np.uint8)
    with pytest.raises(ValueError, match="first=True"):
        agent.act(obs, sample=False)
    assert agent.act(obs, sample=False, first=True).shape == (1,)


def test_features_are_the_filters_first_step_at_its_mean():
    agent = make_agent()
    obs = np.random.default_rng(0).integers(0, 256, (3, 1, 3, SIZE, SIZE), dtype=np.uint8)
    f = agent.features(obs)
    cfg = agent.cfg
    assert f.shape == (3, cfg.z1_dim + cfg.z2_dim)
    assert torch.equal(agent.features(obs), f)  # no sampling


# -- presets and configs


def test_presets_and_task_overrides():
    paper = resolve("slac", TASK, 0, "paper")
    a = paper.agent
    assert paper.action_repeat == 4
    assert (a.render_size, a.sequence_length, a.batch_size, a.model_batch_size) == (64, 8, 256, 32)
    assert (a.depth, a.z1_dim, a.z2_dim, a.latent_hidden, a.hidden_dim) == (32, 32, 256, 256, 256)
    assert (a.seed_steps, a.pretrain_updates, a.replay_capacity) == (10_000, 100_000, 100_000)
    assert (a.model_lr, a.lr, a.tau, a.discount) == (1e-4, 3e-4, 0.005, 0.99)
    assert a.decoder_std == pytest.approx(math.sqrt(0.1))
    assert resolve("slac", "dmc/finger-spin", 0, "paper").action_repeat == 1
    assert resolve("slac", "dmc/walker-walk", 0, "paper").action_repeat == 2
    cpu = resolve("slac", TASK, 0, "cpu").agent
    assert (cpu.depth, cpu.z2_dim, cpu.latent_hidden, cpu.batch_size, cpu.model_batch_size) == (
        16, 128, 128, 32, 16,
    )  # fmt: skip
    # cpu: two SAC updates a step (the reference's one a 4 frames at repeat 8)
    assert (a.sac_updates_per_step, cpu.sac_updates_per_step) == (1, 2)
    assert (cpu.seed_steps, cpu.pretrain_updates) == (2500, 3000)
    # paper: model-only updates on the model's batch; cpu: on 32, online on 16
    assert (a.pretrain_batch_size, cpu.pretrain_batch_size) == (None, 32)
    assert a.kl_warmup_updates == cpu.kl_warmup_updates == 0  # Eq. 7's KL weight throughout
    # cpu: the model's lr warms up (Adam's first steps at 1e-3 spike the KL, docs/slac.md)
    assert (a.model_lr_warmup_updates, cpu.model_lr_warmup_updates) == (0, 1000)
    # cpu: the target critic at DrQ's 0.01, for repeat 8's half the updates a frame
    assert (a.tau, cpu.tau) == (0.005, 0.01)
    assert paper.agent.init_log_alpha == 0.0 and cpu.init_log_alpha == pytest.approx(math.log(0.1))
    # cpu: the actor, critic and temperature at DrQ's lr (the reference's 3e-4)
    assert (a.lr, cpu.lr) == (3e-4, 1e-3)
    # the faster model the cpu schedule needs to reach the cart (docs/slac.md)
    assert cpu.model_lr == 1e-3 and cpu.decoder_std == pytest.approx(math.sqrt(0.004))
    # cpu and debug keep the task table's repeat (cartpole 8, as DrQ's validation curve).
    assert resolve("slac", TASK, 0, "cpu").action_repeat == 8
    assert resolve("slac", "dmc/finger-spin", 0, "cpu").action_repeat == 2


@pytest.mark.parametrize(
    "setting, message",
    [
        ("render_size=84", "render_size=84"),
        ("frame_stack=3", "frame_stack=3"),
        ("model_batch_size=512", "model_batch_size=512"),
        ("kl_warmup_updates=6", "kl_warmup_updates=6"),  # debug pretrains for 5
        ("model_lr_warmup_updates=-1", "model_lr_warmup_updates=-1"),
        ("pretrain_batch_size=0", "pretrain_batch_size=0"),
        ("sac_updates_per_step=0", "sac_updates_per_step=0"),
        ("critic_input=history", "critic_input='history'; valid choices: latent, latent_history"),
    ],
)
def test_bad_settings_fail_with_one_line(cli, tmp_path, setting, message):
    proc = cli("run", "--algo", "slac", "--task", TASK, "--preset", "debug", "--seeds", "1",
               "--out", str(tmp_path), "--set", setting)  # fmt: skip
    assert proc.returncode != 0
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


# -- a whole run


def test_a_debug_run_through_the_command_line(cli, tmp_path):
    proc = cli("run", "--algo", "slac", "--task", TASK, "--preset", "debug", "--seeds", "1",
               "--threads", "1", "--frames", "2000", "--out", str(tmp_path), check=True)  # fmt: skip
    assert "1 of 1 runs done, 0 failed" in proc.stdout
    run = tmp_path / "slac" / "dmc" / "cartpole-swingup" / "seed_0"
    with open(run / "eval.csv") as f:
        evals = list(csv.DictReader(f))
    assert sorted({int(r["frame"]) for r in evals}) == [0, 1000, 2000]
    with open(run / "train.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [125, 250]  # the table's repeat 8: 125 steps
    learned = [r for r in rows if r["model_loss"] != ""]
    assert learned and all(math.isfinite(float(r[k])) for r in learned for k in SLACAgent.metrics)


def test_several_cameras_are_stacked_on_channels_and_all_decoded():
    torch.manual_seed(0)
    cfg = resolve("slac", TASK, 0, "debug").agent
    agent = SLACAgent(cfg, (2, 3, SIZE, SIZE), 1, torch.device("cpu"))
    replay = Replay(1000, 1, 20, 1, seed=0)
    rng = np.random.default_rng(0)
    replay.start_episode(rng.integers(0, 256, (2, 3, SIZE, SIZE), dtype=np.uint8))
    for t in range(20):
        frame = rng.integers(0, 256, (2, 3, SIZE, SIZE), dtype=np.uint8)
        replay.add(rng.uniform(-1, 1, 1), 0.0, 1.0, frame, t == 19)
    w = agent.window(replay, 2)
    assert w["images"].shape[2:] == (6, SIZE, SIZE)  # (B, T + 1, views x 3, H, W)
    z = torch.zeros(1, cfg.z1_dim + cfg.z2_dim)
    assert agent.nets.model.decoder(z).shape == (1, 6, SIZE, SIZE)
    assert math.isfinite(agent.update(replay, 1)["image_log_likelihood"])
    obs = replay.episodes[0].frames[0]
    assert agent.act(obs, sample=False, first=True).shape == (1,)


def test_the_bottleneck_control_is_slacs_first_step_elbo_on_one_frame():
    """experiments/slac_bottleneck_control.py: the `gaussian` loss is -log p(x | z) + KL(q(z1)
    || N(0, I)) per frame up to log p's constant, at the latent's mean without sampling; the
    `deterministic` one is the summed squared error and has no KL."""
    sys.path.insert(0, str(ROOT / "experiments"))
    control = load_script("experiments/slac_bottleneck_control.py")

    torch.manual_seed(0)
    x = torch.rand(3, 3, 64, 64)
    net = control.Bottleneck("gaussian")
    out, kl = net(x, sample=False)
    again, _ = net(x, sample=False)
    assert torch.equal(out, again)  # no noise at the mean
    mean, std = net.z1(net.encoder(x))
    expected_kl = gaussian_kl(mean, std, torch.zeros_like(mean), torch.ones_like(std)).sum(-1)
    torch.testing.assert_close(kl, expected_kl)

    variance = 0.004
    torch.manual_seed(1)
    got = control.loss(net, x, variance)
    torch.manual_seed(1)
    drawn, drawn_kl = net(x)
    log_p = gaussian_log_prob(x, drawn, torch.tensor(math.sqrt(variance))).sum((1, 2, 3))
    constant = x[0].numel() * (0.5 * math.log(2 * math.pi * variance))
    torch.testing.assert_close(got, (-log_p - constant + drawn_kl).mean(), rtol=1e-5, atol=1e-2)

    det = control.Bottleneck("deterministic")
    out, kl = det(x)
    assert torch.count_nonzero(kl) == 0
    torch.testing.assert_close(
        control.loss(det, x, variance), ((out - x) ** 2).sum((1, 2, 3)).mean()
    )


def test_the_published_curve_script_reads_trials_and_the_bar(tmp_path, monkeypatch, capsys):
    # The authors' CSV layout (data/slac/*.csv): a row per trial and evaluation.
    data = tmp_path / "data" / "slac"
    data.mkdir(parents=True)
    head = ",domain_name,task_name,action_repeat,decoder_var,trial_id,"
    lines = [head + "AverageReturnEvalPolicy,OriginalEnvironmentSteps,NumberOfEpisodes"]
    curves = {"0": (200.0, 250.0, 260.0), "1": (190.0, 300.0, 212.0)}
    for trial, returns in curves.items():
        for i, (frames, ret) in enumerate(zip((80000, 90000, 100000), returns)):
            lines.append(f"{i},cartpole,swingup,4.0,0.004,{trial},{ret},{frames},{frames / 1000}")
    (data / "dm_control_cartpole_swingup_slac.csv").write_text("\n".join(lines) + "\n")
    script = load_script("experiments/slac_published_curve.py")
    read = script.read_curves(data / "dm_control_cartpole_swingup_slac.csv")
    assert read[("4.0", "0.004", "1")] == {80000: 190.0, 90000: 300.0, 100000: 212.0}
    monkeypatch.setattr("sys.argv", ["x", "--reference", str(tmp_path)])
    script.main()
    out = capsys.readouterr().out
    # trial 1 is at 212 at 100k: not above 213; the lowest and the medians per frame
    assert "2 trials; lowest 190 250 212; median 195 275 236; 1 of 2 above 213" in out
    monkeypatch.setattr("sys.argv", ["x", "--reference", str(tmp_path), "--task", "walker_run"])
    with pytest.raises(SystemExit, match="no data/slac/dm_control_walker_run_slac.csv"):
        script.main()
