"""RAD and DrQ: shapes, gradient isolation, state round trips."""

import numpy as np
import pytest
import torch

from algorithms import ALGORITHMS
from algorithms.common.augment import center_crop
from algorithms.common.pixel_sac import update_actor_and_temperature
from algorithms.common.replay import Replay
from harness.config import resolve

SIZE = {"rad": 40, "drq": 32}


def make_agent(algo: str):
    torch.manual_seed(0)
    cfg = resolve(algo, "dmc/cartpole-swingup", 0, "debug").agent
    size = cfg.render_size
    agent = ALGORITHMS[algo].agent(
        cfg, (1, 3 * cfg.frame_stack, size, size), 1, torch.device("cpu")
    )
    replay = Replay(1000, cfg.frame_stack, 20, 1, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(2):
        replay.start_episode(rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8))
        for t in range(20):
            replay.add(
                rng.uniform(-1, 1, 1),
                rng.uniform(),
                1.0,
                rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8),
                t == 19,
            )
    return agent, replay


def grads(module) -> list:
    return [p.grad for p in module.parameters()]


@pytest.mark.parametrize("algo", ["rad", "drq"])
def test_act_shapes_and_bounds(algo):
    agent, replay = make_agent(algo)
    obs = replay.sample_transitions(1)["obs"][0]
    for sample in (True, False):
        a = agent.act(obs, sample=sample)
        assert a.shape == (1,) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(agent.act(obs, sample=False), agent.act(obs, sample=False))


@pytest.mark.parametrize("algo", ["rad", "drq"])
def test_actor_loss_reaches_only_actor_and_its_head(algo):
    agent, replay = make_agent(algo)
    nets = agent.nets
    batch = replay.sample_transitions(8)
    obs = agent._obs(batch["obs"])
    if algo == "rad":
        obs = agent.augment(obs)
    before = {k: v.clone() for k, v in nets.state_dict().items()}
    nets.zero_grad(set_to_none=True)
    update_actor_and_temperature(nets, agent.actor_opt, agent.alpha_opt, obs)
    # No gradient reached the critic side, and its values did not move.
    for module in (nets.trunk, nets.critic_head, nets.critic):
        assert all(g is None for g in grads(module))
    for name, value in nets.state_dict().items():
        if name.startswith(("trunk.", "critic_head.", "critic.", "target_")):
            assert torch.equal(value, before[name]), name
    assert any(
        not torch.equal(nets.state_dict()[k], before[k]) for k in before if k.startswith("actor.")
    )


@pytest.mark.parametrize("algo", ["rad", "drq"])
def test_encoder_is_trained_by_the_critic(algo):
    agent, replay = make_agent(algo)
    nets = agent.nets
    trunk_before = [p.clone() for p in nets.trunk.parameters()]
    actor_before = [p.clone() for p in nets.actor.parameters()]
    batch = replay.sample_transitions(8)
    obs, next_obs = agent._obs(batch["obs"]), agent._obs(batch["next_obs"])
    action = torch.as_tensor(batch["action"])
    reward = torch.as_tensor(batch["reward"])[:, None]
    discount = torch.as_tensor(batch["discount"])[:, None]
    nets.zero_grad(set_to_none=True)
    if algo == "drq":
        agent.update_critic([obs, obs], action, reward, discount, [next_obs, next_obs])
    else:
        agent.update_critic(agent.augment(obs), action, reward, discount, agent.augment(next_obs))
    assert all(g is not None and g.abs().sum() > 0 for g in grads(nets.trunk))
    assert any(not torch.equal(a, b) for a, b in zip(trunk_before, nets.trunk.parameters()))
    # The critic's step leaves the actor and its head alone.
    assert all(g is None for g in grads(nets.actor)) and all(
        g is None for g in grads(nets.actor_head)
    )
    assert all(torch.equal(a, b) for a, b in zip(actor_before, nets.actor.parameters()))


@pytest.mark.parametrize("algo", ["rad", "drq"])
def test_features_are_what_the_critic_reads_on_the_acting_input(algo):
    agent, replay = make_agent(algo)
    batch = replay.sample_transitions(6)
    features = agent.features(batch["obs"])
    assert features.shape == (6, agent.cfg.feature_dim) and features.dtype == torch.float32
    assert not features.requires_grad
    torch.testing.assert_close(agent.features(batch["obs"]), features, rtol=0, atol=0)
    # The critic's step on the input the agent acts on (RAD's centre crop, DrQ's unshifted
    # frames) feeds its Q networks exactly these features.
    seen = []
    agent.nets.critic.register_forward_hook(lambda m, args, out: seen.append(args[0].detach()))
    obs, next_obs = agent._obs(batch["obs"]), agent._obs(batch["next_obs"])
    if algo == "rad":
        obs = center_crop(obs, agent.cfg.image_size)
        next_obs = center_crop(next_obs, agent.cfg.image_size)
    rest = (torch.as_tensor(batch["action"]), torch.ones(6, 1), torch.ones(6, 1))
    if algo == "drq":
        agent.update_critic([obs], *rest, [next_obs])
    else:
        agent.update_critic(obs, *rest, next_obs)
    torch.testing.assert_close(seen[0], features, rtol=0, atol=0)


def test_drq_target_averages_k_shifts():
    agent, replay = make_agent("drq")
    assert agent.cfg.target_augs == 2 and agent.cfg.q_augs == 2  # the paper's K = M = 2
    nets, gamma = agent.nets, agent.cfg.discount
    batch = replay.sample_transitions(4)
    obs, next_obs = agent._obs(batch["obs"]), agent._obs(batch["next_obs"])
    other = torch.flip(next_obs, dims=(-1,))  # a second, different "shift"
    action = torch.as_tensor(batch["action"])
    reward, discount = torch.full((4, 1), 0.5), torch.ones(4, 1)

    def target_of(x):  # draws the policy's noise in the same order as the update
        with torch.no_grad():
            a, log_pi, _ = nets.actor.sample(nets.actor_features(x))
            q1, q2 = nets.target_critic(nets.target_features(x), a)
            return reward + gamma * (torch.min(q1, q2) - nets.alpha * log_pi)

    torch.manual_seed(7)
    t1, t2 = target_of(next_obs), target_of(other)
    assert not torch.allclose(t1, t2)
    torch.manual_seed(7)
    metrics = agent.update_critic([obs], action, reward, discount, [next_obs, other])
    assert metrics["target_q"] == pytest.approx(((t1 + t2) / 2).mean().item(), rel=1e-5)


@pytest.mark.parametrize("algo", ["rad", "drq"])
def test_state_dict_round_trip(algo):
    agent, replay = make_agent(algo)
    for step in range(1, 5):
        agent.update(replay, step)
    clone, _ = make_agent(algo)
    clone.load_state_dict(agent.state_dict())
    obs = replay.sample_transitions(1)["obs"][0]
    np.testing.assert_array_equal(agent.act(obs, sample=False), clone.act(obs, sample=False))
    assert (
        clone.critic_opt.state_dict()["state"].keys()
        == agent.critic_opt.state_dict()["state"].keys()
    )


@pytest.mark.parametrize("algo, squashed", [("rad", False), ("drq", True)])
def test_encoder_features_follow_each_papers_head(algo, squashed):
    # RAD's reference encoder keeps the LayerNorm output (output_logits=True); DrQ's, like
    # SAC-AE's, squashes it with tanh.
    agent, replay = make_agent(algo)
    nets = agent.nets
    obs = agent._obs(replay.sample_transitions(16)["obs"])
    if algo == "rad":
        obs = agent.augment(obs)
    with torch.no_grad():
        conv = nets.trunk(obs)
        for head in (nets.critic_head, nets.actor_head, nets.target_head):
            linear, norm = head.net[0], head.net[1]
            expected = norm(linear(conv))
            if squashed:
                expected = torch.tanh(expected)
            torch.testing.assert_close(head(conv), expected)
    features = nets.critic_features(obs).detach()
    assert (features.abs().max() < 1.0) == squashed


def test_drq_fused_augs_gives_the_losses_of_one_pass_per_shift(monkeypatch):
    """fused_augs encodes the M (K) shifts as one batch: the same losses, up to rounding (the
    policy's noise held at 0: one draw of 2B and two of B need not give the same numbers)."""
    import copy
    import dataclasses

    from algorithms.common.augment import random_shift

    agent, replay = make_agent("drq")
    fused = copy.deepcopy(agent)
    fused.cfg = dataclasses.replace(agent.cfg, fused_augs=True)
    batch = replay.sample_transitions(8)
    obs, next_obs = agent._obs(batch["obs"]), agent._obs(batch["next_obs"])
    obs_augs = [random_shift(obs, agent.cfg.pad) for _ in range(2)]
    next_augs = [random_shift(next_obs, agent.cfg.pad) for _ in range(2)]
    rest = (torch.as_tensor(batch["action"]), torch.full((8, 1), 0.5), torch.ones(8, 1))
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)
    a = agent.update_critic(obs_augs, *rest, next_augs)
    b = fused.update_critic(obs_augs, *rest, next_augs)
    for key in a:
        assert float(b[key]) == pytest.approx(float(a[key]), rel=1e-5), key
