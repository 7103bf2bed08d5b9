"""The SMuCo agent: config checks, its named readings and scale-only presets, loss switches and
gradient isolation, what SAC reads (views, crops, target encoder, one encoding), acting, state
round trips, and smoke runs through the real CLI for every loss combination of Figure 5(a)."""

import csv
import itertools
import json

import numpy as np
import pytest
import torch

from algorithms.common.replay import Replay
from algorithms.smuco import PRESETS, READINGS, SMuCoAgent, SMuCoConfig
from algorithms.smuco.agent import fixed_offsets
from algorithms.smuco.model import ll_loss, rec_loss, tc_loss
from harness.cli import main as cli_main
from harness.config import resolve

TASK = "dmc/cartpole-swingup"
COMBOS = [c for c in itertools.product([True, False], repeat=3) if any(c)]
"""The seven non-empty combinations of (use_rec, use_ll, use_tc)."""


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small tensors run faster on one thread, above all on a machine whose cores are busy."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def make_agent(**overrides):
    torch.manual_seed(0)
    sets = {k: str(v) for k, v in overrides.items()}
    cfg = resolve("smuco", TASK, 0, "debug", overrides=sets).agent
    size = cfg.render_size
    agent = SMuCoAgent(cfg, (1, 3 * cfg.frame_stack, size, size), 1, torch.device("cpu"))
    replay = Replay(1000, cfg.frame_stack, 20, 1, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(2):
        replay.start_episode(rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8))
        for t in range(20):
            frame = rng.integers(0, 256, (1, 3, size, size), dtype=np.uint8)
            replay.add(rng.uniform(-1, 1, 1), rng.uniform(), 1.0, frame, t == 19)
    return agent, replay


def sample(agent, replay):
    cfg = agent.cfg
    batch = replay.sample_sequences(cfg.batch_size, cfg.seq_len)
    views = agent.sequence_views(torch.as_tensor(batch["obs"]))
    return views, torch.as_tensor(batch["action"])


def got_grad(module) -> bool:
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())


def no_grad(module) -> bool:
    return all(p.grad is None for p in module.parameters())


# -- config


def test_all_loss_terms_off_is_refused_naming_the_fields():
    with pytest.raises(ValueError, match="use_rec, use_ll and use_tc"):
        SMuCoConfig(use_rec=False, use_ll=False, use_tc=False)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"view_size": 80}, "view_size"),
        ({"num_views": 0}, "num_views"),
        ({"seq_len": 0}, "seq_len"),
        ({"view_generator": "blur"}, "view_generator"),
        ({"sac_input": "mode"}, "sac_input"),
        ({"view_windows": "grid"}, "view_windows"),
        ({"view_windows": "fixed", "view_generator": "rotate"}, "view_windows"),
        ({"ll_inputs": "history"}, "ll_inputs"),
        ({"reading": "best"}, "reading"),
        ({"critic_crops": -1}, "critic_crops"),
        ({"cross_view_alpha": -0.1}, "cross_view_alpha"),
        ({"encoder_tau": 0.0}, "encoder_tau"),
        ({"ll_weight": 0.0}, "ll_weight"),
        ({"discount": 1.5}, "discount"),
    ],
)
def test_bad_values_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SMuCoConfig(**kwargs)


def test_paper_defaults():
    cfg = SMuCoConfig()
    assert (cfg.num_views, cfg.seq_len, cfg.batch_size, cfg.latent_dim) == (10, 10, 256, 64)
    assert (cfg.lr, cfg.discount, cfg.hidden_dim, cfg.encoder_fc_dim) == (1e-3, 0.99, 256, 2048)
    assert cfg.use_rec and cfg.use_ll and cfg.use_tc and cfg.view_generator == "crop"


SCALE_KEYS = {
    "render_size",
    "view_size",
    "num_views",
    "seq_len",
    "batch_size",
    "latent_dim",
    "encoder_fc_dim",
    "num_filters",
    "hidden_dim",
    "prior_hidden_dim",
    "seed_steps",
}


def test_presets_change_only_the_scale_and_readings_only_the_method():
    assert all(set(values) <= SCALE_KEYS for values in PRESETS.values())
    assert READINGS["default"] == {}
    assert all(not set(values) & SCALE_KEYS for values in READINGS.values())


@pytest.mark.parametrize("preset", ["paper", "cpu", "debug"])
@pytest.mark.parametrize("name", list(READINGS))
def test_a_reading_sets_its_choices_under_every_preset_and_a_set_wins(preset, name):
    base = resolve("smuco", TASK, 0, preset).agent
    cfg = resolve("smuco", TASK, 0, preset, overrides={"reading": name}).agent
    assert cfg.reading == name and base.reading == "default"
    changed = {
        f: getattr(cfg, f)
        for f in SMuCoConfig.__dataclass_fields__
        if getattr(cfg, f) != getattr(base, f)
    }
    assert changed == READINGS[name] | {"reading": name} if name != "default" else changed == {}
    # The critic trains the encoders in every reading but the literal one (Algorithm 1).
    assert cfg.critic_trains_encoder == (name != "literal")
    on_top = resolve(
        "smuco", TASK, 0, preset, overrides={"reading": name, "critic_trains_encoder": "false"}
    ).agent
    assert not on_top.critic_trains_encoder and on_top.reading == name


def test_an_unknown_reading_is_one_line_naming_the_valid_ones(tmp_path, capsys):
    code = cli_main(
        ["run", "--algo", "smuco", "--task", TASK, "--preset", "debug", "--out", str(tmp_path),
         "--set", "reading=best"]
    )  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "reading=best" in err and all(name in err for name in READINGS)
    assert not any(tmp_path.iterdir())


# -- loss switches and gradient isolation


@pytest.mark.parametrize("use_rec,use_ll,use_tc", COMBOS)
def test_each_switch_removes_its_term(use_rec, use_ll, use_tc):
    agent, replay = make_agent(use_rec=use_rec, use_ll=use_ll, use_tc=use_tc)
    model = agent.model
    views, action = sample(agent, replay)
    metrics = agent.update_representation(views, action)
    on = {"rec_loss": use_rec, "ll_loss": use_ll, "tc_loss": use_tc}
    assert {k for k in on if on[k]} == {k for k in metrics if k in on}
    metrics = {k: float(v) for k, v in metrics.items()}  # 0-d tensors, as the loop reads them
    assert metrics["rep_loss"] == pytest.approx(sum(metrics.get(k, 0.0) for k in on), rel=1e-5)
    # Decoders are trained by L_LL alone and the prior by L_TC alone.
    assert got_grad(model.decoders) if use_ll else no_grad(model.decoders)
    assert got_grad(model.prior) if use_tc else no_grad(model.prior)
    assert all(got_grad(enc) for enc in model.encoders)
    # Nothing reached SAC's networks.
    assert no_grad(agent.critic) and no_grad(agent.actor) and agent.log_alpha.grad is None


def test_every_term_sends_gradient_to_every_encoder():
    agent, replay = make_agent()
    model, cfg = agent.model, agent.cfg
    views, action = sample(agent, replay)
    b, steps = views.shape[:2]
    post = model.posterior(views.flatten(0, 1)).unflatten(0, (b, steps))
    z = post.rsample()
    recon = model.decode(z[:, 1:].flatten(0, 1)).unflatten(0, (b, steps - 1))
    terms = {
        "rec": rec_loss(post[:, :-1], cfg.num_views),
        "ll": ll_loss(recon, views[:, 1:] / 255.0 - 0.5, None)[0],
        "tc": tc_loss(post[:, 1:], model.prior(z[:, :-1], action)),
    }
    for name, loss in terms.items():
        for v, enc in enumerate(model.encoders):
            grads = torch.autograd.grad(loss, list(enc.parameters()), retain_graph=True)
            assert any(g.abs().sum() > 0 for g in grads), f"{name} gives view {v} no gradient"


def transitions(agent, replay):
    """The N transitions SAC trains on in one update: obs, action, reward, discount, next."""
    cfg = agent.cfg
    batch = replay.sample_sequences(cfg.batch_size, cfg.seq_len)
    return agent.sac_batch(*(torch.as_tensor(batch[k]) for k in OBS_ACTION_REWARD_DISCOUNT))


OBS_ACTION_REWARD_DISCOUNT = ("obs", "action", "reward", "discount")


@pytest.mark.parametrize("sac_transitions", ["all", "one"])
def test_sac_batch_pairs_each_step_with_the_next(sac_transitions):
    agent, replay = make_agent(sac_transitions=sac_transitions, seq_len=3)
    batch = {k: torch.as_tensor(v) for k, v in replay.sample_sequences(4, 3).items()}
    torch.manual_seed(5)
    obs, action, reward, discount, next_obs = agent.sac_batch(
        *(batch[k] for k in OBS_ACTION_REWARD_DISCOUNT)
    )
    torch.manual_seed(5)
    rows, steps = agent.sac_steps(4, 3)
    assert obs.shape[0] == (4 * 3 if sac_transitions == "all" else 4) == len(rows)
    assert torch.equal(obs, batch["obs"][rows, steps])
    assert torch.equal(next_obs, batch["obs"][rows, steps + 1])
    assert torch.equal(action, batch["action"][rows, steps])
    assert torch.equal(reward[:, 0], batch["reward"][rows, steps]) and reward.shape[1] == 1
    assert torch.equal(discount[:, 0], batch["discount"][rows, steps])


@pytest.mark.parametrize("critic_trains_encoder", [False, True])
def test_critic_reaches_the_encoder_only_when_switched_on(critic_trains_encoder):
    agent, replay = make_agent(critic_trains_encoder=critic_trains_encoder)
    model = agent.model
    agent.update_representation(*sample(agent, replay))
    model.zero_grad(set_to_none=True)
    before = [p.clone() for p in agent.actor.parameters()]
    _, h = agent.update_critic(*transitions(agent, replay))
    assert got_grad(agent.critic) and not h.requires_grad
    enc_ok = got_grad(model.encoders) if critic_trains_encoder else no_grad(model.encoders)
    assert enc_ok and no_grad(model.decoders) and no_grad(model.prior)
    assert no_grad(agent.actor)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.actor.parameters()))


def test_sac_reads_the_posterior_of_the_acting_views_and_features_give_its_mean():
    agent, replay = make_agent(sac_input="mean")
    obs = transitions(agent, replay)[0]
    z = agent.sac_features(obs, 0)
    with torch.no_grad():
        acted = agent.model.posterior(agent.acting_views(obs)).mean
    torch.testing.assert_close(z, acted)
    torch.testing.assert_close(agent.features(obs.numpy()), acted)
    assert agent.features(obs.numpy()).shape == (obs.shape[0], agent.cfg.latent_dim)


@pytest.mark.parametrize("crops", [1, 2, 3])
def test_critic_crops_are_random_crops_stacked_crop_major(crops):
    agent, replay = make_agent(sac_input="mean")
    obs = transitions(agent, replay)[0]
    views = agent.sac_views(obs, crops)
    n, cfg = obs.shape[0], agent.cfg
    assert views.shape == (crops * n, cfg.num_views, obs.shape[2], cfg.view_size, cfg.view_size)
    # Each crop is a window of its own observation: found somewhere in that render.
    room = cfg.render_size - cfg.view_size + 1
    for c in range(crops):
        for i in (0, n - 1):
            view = views[c * n + i, 0]
            found = any(
                torch.equal(
                    obs[i, 0, :, y : y + cfg.view_size, x : x + cfg.view_size].float(), view
                )
                for y in range(room)
                for x in range(room)
            )
            assert found
    if crops > 1:  # independent draws
        assert not torch.equal(views[:n], views[n : 2 * n])


def encoder_images(agent) -> dict[str, int]:
    """Counts the images each call of view 0's online and target encoder sees."""
    seen = {"online": 0, "target": 0}

    def hook(name):
        def count(module, args, out):
            seen[name] += args[0].shape[0]

        return count

    agent.model.encoders[0].register_forward_hook(hook("online"))
    if agent.target_encoders is not None:
        agent.target_encoders[0].register_forward_hook(hook("target"))
    return seen


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"critic_trains_encoder": False},
        {"target_encoder": True, "critic_crops": 2, "target_crops": 3},
        {"sac_transitions": "one", "critic_crops": 1},
    ],
)
def test_an_update_encodes_each_view_once_per_use(overrides):
    """Eq. 8's views, SAC's next views (K crops) and SAC's views (M crops) are each encoded
    once: the critic's pass with gradient is also the actor's input."""
    agent, replay = make_agent(**overrides)
    cfg = agent.cfg
    seen = encoder_images(agent)
    agent.update(replay, 1)
    b, t = cfg.batch_size, cfg.seq_len
    n = b * t if cfg.sac_transitions == "all" else b
    k, m = max(cfg.target_crops, 1), max(cfg.critic_crops, 1)
    if cfg.target_encoder:
        assert seen == {"online": b * (t + 1) + m * n, "target": k * n}
    else:
        assert seen == {"online": b * (t + 1) + (k + m) * n, "target": 0}


def test_target_encoder_is_a_polyak_copy_that_the_target_reads():
    agent, replay = make_agent(target_encoder=True, encoder_tau=0.25)
    before = [p.clone() for p in agent.target_encoders.parameters()]
    assert all(
        torch.equal(a, b) for a, b in zip(before, agent.model.encoders.parameters(), strict=True)
    )
    calls = []
    posterior = agent.model.posterior
    agent.model.posterior = lambda views, encoders=None: (
        calls.append(encoders) or posterior(views, encoders)
    )
    agent.update(replay, 1)
    assert calls[0] is agent.target_encoders  # the TD target's next z
    assert all(c is None for c in calls[1:])  # the critic's own z: the online encoders
    assert all(p.grad is None and not p.requires_grad for p in agent.target_encoders.parameters())
    for old, online, target in zip(
        before, agent.model.encoders.parameters(), agent.target_encoders.parameters(), strict=True
    ):
        torch.testing.assert_close(target, old + 0.25 * (online - old))
    assert any(not torch.equal(o, t) for o, t in zip(before, agent.model.encoders.parameters()))


def test_td_target_averages_k_crops_and_the_loss_m_crops(monkeypatch):
    agent, replay = make_agent(critic_crops=3, target_crops=2)
    obs, action, reward, discount, next_obs = transitions(agent, replay)
    n = obs.shape[0]
    seen = {}
    critic, target_critic = agent.critic.forward, agent.target_critic.forward

    def record(name, forward):
        def call(h, a):
            seen[name] = h.shape[0]
            return forward(h, a)

        return call

    monkeypatch.setattr(agent.critic, "forward", record("critic", critic))
    monkeypatch.setattr(agent.target_critic, "forward", record("target", target_critic))
    metrics, h = agent.update_critic(obs, action, reward, discount, next_obs)
    assert seen == {"critic": 3 * n, "target": 2 * n} and h.shape == (n, agent.cfg.latent_dim)
    assert torch.isfinite(metrics["critic_loss"])


@pytest.mark.parametrize("num_views", [1, 2, 3, 5, 10])
@pytest.mark.parametrize("render,view", [(40, 32), (76, 64), (20, 16)])
def test_fixed_windows_lie_inside_the_image_and_differ(num_views, render, view):
    offsets = fixed_offsets(num_views, render, view)
    assert len(offsets) == num_views
    assert all(0 <= y <= render - view and 0 <= x <= render - view for y, x in offsets)
    if num_views == 1:
        assert offsets == [((render - view) // 2, (render - view) // 2)]
    else:
        assert len(set(offsets)) == num_views


def test_fixed_windows_train_and_act_on_the_same_views():
    agent, replay = make_agent(view_windows="fixed", num_views=3)
    batch = replay.sample_sequences(agent.cfg.batch_size, agent.cfg.seq_len)
    obs = torch.as_tensor(batch["obs"])
    views = agent.sequence_views(obs)
    s = agent.cfg.view_size
    for v, (top, left) in enumerate(fixed_offsets(3, agent.cfg.render_size, s)):
        window = obs[:, :, 0, :, top : top + s, left : left + s].float()
        torch.testing.assert_close(views[:, :, v], window, rtol=0, atol=0)
    acted = agent.acting_views(obs[:, 0])
    torch.testing.assert_close(acted, views[:, 0], rtol=0, atol=0)


def test_transition_likelihood_reads_z_t_z_prev_and_the_action():
    agent, replay = make_agent(ll_inputs="transition")
    cfg = agent.cfg
    fc = agent.model.decoders[0].fc[0]
    assert fc.in_features == 2 * cfg.latent_dim + 1
    metrics = agent.update_representation(*sample(agent, replay))
    assert torch.isfinite(metrics["ll_loss"]) and got_grad(agent.model.prior)


def test_cross_view_term_and_ll_weight_enter_eq_8_as_weighted_terms():
    agent, replay = make_agent(cross_view_alpha=0.5, ll_weight=0.1)
    torch.manual_seed(1)
    metrics = agent.update_representation(*sample(agent, replay))
    assert set(metrics) >= {"cross_view_loss", "ll_loss"} and "cross_view_loss" in agent.metrics
    total = sum(float(metrics[k]) for k in ("rec_loss", "ll_loss", "tc_loss", "cross_view_loss"))
    assert float(metrics["rep_loss"]) == pytest.approx(total, rel=1e-5)
    plain, replay2 = make_agent(ll_weight=1.0)
    torch.manual_seed(1)
    unweighted = plain.update_representation(*sample(plain, replay2))
    assert float(metrics["ll_loss"]) == pytest.approx(0.1 * float(unweighted["ll_loss"]), rel=1e-4)


def test_actor_step_trains_only_actor_and_temperature():
    agent, replay = make_agent()
    h = torch.randn(6, agent.cfg.latent_dim)
    critic_before = [p.clone() for p in agent.critic.parameters()]
    agent.model.zero_grad(set_to_none=True)
    agent.update_actor_and_temperature(h)
    assert got_grad(agent.actor) and agent.log_alpha.grad is not None
    assert no_grad(agent.critic) and no_grad(agent.model)
    assert all(torch.equal(a, b) for a, b in zip(critic_before, agent.critic.parameters()))


# -- the whole update, acting, checkpoints


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"views_over_time": "fresh", "sac_transitions": "one", "sac_input": "mean"},
        {"prior_expert": "standard_normal", "critic_trains_encoder": False},
        {"view_generator": "grayscale", "learn_decoder_std": False},
        *({"reading": name} for name in READINGS),
        {"view_generator": "rotate", "num_views": 1, "seq_len": 1},
        {"view_generator": "color_jitter", "num_views": 5, "seq_len": 6},
    ],
)
def test_update_returns_its_declared_metrics(overrides):
    agent, replay = make_agent(**overrides)
    for step in range(1, 3):
        metrics = agent.update(replay, step)
        assert set(metrics) == set(agent.metrics)
        assert all(torch.isfinite(torch.as_tensor(v)) for v in metrics.values())


def test_act_shapes_bounds_and_deterministic_evaluation():
    agent, replay = make_agent()
    obs = replay.sample_transitions(1)["obs"][0]
    for sample_ in (True, False):
        a = agent.act(obs, sample=sample_)
        assert a.shape == (1,) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(agent.act(obs, sample=False), agent.act(obs, sample=False))


@pytest.mark.parametrize("reading", ["default", "drq"])
def test_state_dict_round_trip(reading):
    agent, replay = make_agent(reading=reading)
    for step in range(1, 4):
        agent.update(replay, step)
    clone, _ = make_agent(reading=reading)
    clone.load_state_dict(agent.state_dict())
    obs = replay.sample_transitions(1)["obs"][0]
    np.testing.assert_array_equal(agent.act(obs, sample=False), clone.act(obs, sample=False))
    assert clone.log_alpha.item() == agent.log_alpha.item()
    if agent.target_encoders is not None:
        for a, b in zip(agent.target_encoders.parameters(), clone.target_encoders.parameters()):
            assert torch.equal(a, b)
    for name, opt in agent.optimizers.items():
        assert (
            clone.optimizers[name].state_dict()["state"].keys() == opt.state_dict()["state"].keys()
        )


# -- smoke runs through the real CLI


def run_dir(out):
    return out / "smuco" / "dmc" / "cartpole-swingup" / "seed_0"


def test_cli_smoke_run_debug_preset(tmp_path, cli):
    out = tmp_path / "runs"
    cli(
        "run",
        "--algo",
        "smuco",
        "--task",
        TASK,
        "--preset",
        "debug",
        "--out",
        str(out),
        "--threads",
        "1",
        "--no-progress",
        "--frames",
        "1000",
        "--set",
        "num_views=3",
        "--set",
        "seq_len=4",
        "--set",
        "eval_episodes=1",
        check=True,
    )
    run = run_dir(out)
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "done" and status["frames_done"] == 1000
    config = json.loads((run / "config.json").read_text())
    assert config["agent"]["num_views"] == 3 and config["agent"]["seq_len"] == 4
    with open(run / "train.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(rows[-1][k] != "" for k in ("rec_loss", "ll_loss", "tc_loss", "q"))


@pytest.mark.parametrize("use_rec,use_ll,use_tc", COMBOS)
def test_cli_runs_every_loss_combination(tmp_path, use_rec, use_ll, use_tc):
    # The real command line, in this process to spare a Python start per combination, on
    # episodes of 10 agent steps (action repeat 100) to keep each run to a few seconds.
    out = tmp_path / "runs"
    code = cli_main(
        [
            "run", "--algo", "smuco", "--task", TASK, "--preset", "debug", "--out", str(out),
            "--threads", "1", "--no-progress", "--frames", "1000",
            "--set", "action_repeat=100", "--set", "seed_steps=4", "--set", "eval_episodes=1",
            "--set", f"use_rec={use_rec}", "--set", f"use_ll={use_ll}", "--set", f"use_tc={use_tc}",
        ]
    )  # fmt: skip
    assert code == 0
    with open(run_dir(out) / "train.csv") as f:
        row = next(csv.DictReader(f))
    for key, on in (("rec_loss", use_rec), ("ll_loss", use_ll), ("tc_loss", use_tc)):
        assert (key in row) == on and (not on or row[key] != "")


def test_cli_refuses_all_terms_off(tmp_path, capsys):
    code = cli_main(
        [
            "run", "--algo", "smuco", "--task", TASK, "--preset", "debug", "--out", str(tmp_path),
            "--set", "use_rec=false", "--set", "use_ll=false", "--set", "use_tc=false",
        ]
    )  # fmt: skip
    assert code == 2 and "use_rec, use_ll and use_tc" in capsys.readouterr().err
