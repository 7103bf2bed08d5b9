"""The SMuCo agent: config checks, loss switches and gradient isolation, acting, state round
trips, and smoke runs through the real CLI for every loss combination of Figure 5(a)."""

import csv
import itertools
import json

import numpy as np
import pytest
import torch

from algorithms.common.replay import Replay
from algorithms.smuco import SMuCoAgent, SMuCoConfig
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
        ({"sac_views": "stored"}, "sac_views"),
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


def test_only_the_cpu_preset_lets_the_critic_train_the_encoders():
    # Algorithm 1 (line 12) as the paper preset; Section 3's co-training reading on the cpu
    # preset, where Eq. 8 alone does not give SAC a usable z (docs/smuco.md); a --set wins.
    on = {p: resolve("smuco", TASK, 0, p).agent.critic_trains_encoder for p in ("paper", "cpu")}
    assert on == {"paper": False, "cpu": True}
    off = {"critic_trains_encoder": "false"}
    assert not resolve("smuco", TASK, 0, "cpu", overrides=off).agent.critic_trains_encoder


# -- loss switches and gradient isolation


@pytest.mark.parametrize("use_rec,use_ll,use_tc", COMBOS)
def test_each_switch_removes_its_term(use_rec, use_ll, use_tc):
    agent, replay = make_agent(use_rec=use_rec, use_ll=use_ll, use_tc=use_tc)
    model = agent.model
    views, action = sample(agent, replay)
    metrics, _, _ = agent.update_representation(views, action)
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


@pytest.mark.parametrize("critic_trains_encoder", [False, True])
def test_critic_reaches_the_encoder_only_when_switched_on(critic_trains_encoder):
    agent, replay = make_agent(critic_trains_encoder=critic_trains_encoder)
    model = agent.model
    views, action = sample(agent, replay)
    _, post, z = agent.update_representation(views, action)
    model.zero_grad(set_to_none=True)
    pick = agent.sac_steps(*action.shape[:2])
    h = z.detach()
    reward = torch.rand(action.shape[:2])
    discount = torch.ones(action.shape[:2])
    before = [p.clone() for p in agent.actor.parameters()]
    agent.update_critic(
        h[:, :-1][pick], action[pick], reward[pick], discount[pick], h[:, 1:][pick], views, pick
    )
    assert got_grad(agent.critic)
    enc_ok = got_grad(model.encoders) if critic_trains_encoder else no_grad(model.encoders)
    assert enc_ok and no_grad(model.decoders) and no_grad(model.prior)
    assert no_grad(agent.actor)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.actor.parameters()))


def critic_input(agent, replay, monkeypatch):
    """What SAC's critic was given by one update, and the batch of sequences it came from."""
    seen = {}

    def update_critic(h_obs, *rest):
        seen["h"] = h_obs
        return {}

    monkeypatch.setattr(agent, "update_critic", update_critic)
    monkeypatch.setattr(agent, "update_actor_and_temperature", lambda h: {})
    state = replay.rng.bit_generator.state
    agent.update(replay, 1)
    replay.rng.bit_generator.state = state  # the same sequences again
    return seen["h"], replay.sample_sequences(agent.cfg.batch_size, agent.cfg.seq_len)


@pytest.mark.parametrize("sac_views", ["act", "train"])
def test_sac_reads_the_representation_of_the_views_it_is_told_to(sac_views, monkeypatch):
    """sac_views=act: SAC trains on the posterior of the centre views the agent acts on;
    sac_views=train: on the posterior of Eq. 8's held random crops, which differ."""
    agent, replay = make_agent(sac_views=sac_views, act_views="center", sac_input="mean")
    h, batch = critic_input(agent, replay, monkeypatch)
    obs = torch.as_tensor(batch["obs"])  # (B, T+1, cams, 3S, H, W)
    with torch.no_grad():
        post = agent.model.posterior(agent.acting_views(obs[:, :-1].flatten(0, 1)))
    acted = post.mean.unflatten(0, obs.shape[:1] + (obs.shape[1] - 1,))
    pick = agent.sac_steps(*batch["action"].shape[:2])
    close = torch.allclose(h, acted[pick], atol=1e-6)
    assert close if sac_views == "act" else not close


def test_features_are_the_z_sac_reads_on_the_acting_views(monkeypatch):
    agent, replay = make_agent(sac_views="act", act_views="center", sac_input="mean")
    h, batch = critic_input(agent, replay, monkeypatch)
    b, steps = batch["obs"].shape[:2]
    z = agent.features(batch["obs"].reshape(b * steps, *batch["obs"].shape[2:]))
    assert z.shape == (b * steps, agent.cfg.latent_dim) and z.dtype == torch.float32
    assert not z.requires_grad
    torch.testing.assert_close(agent.features(batch["obs"][:, 0]), z.unflatten(0, (b, steps))[:, 0])
    pick = agent.sac_steps(*batch["action"].shape[:2])
    torch.testing.assert_close(h, z.unflatten(0, (b, steps))[pick], rtol=0, atol=1e-6)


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
        {"prior_expert": "standard_normal", "act_views": "center", "critic_trains_encoder": True},
        {"view_generator": "grayscale", "learn_decoder_std": False},
        {"view_generator": "rotate", "num_views": 1, "seq_len": 1},
        {"view_generator": "color_jitter", "num_views": 5, "seq_len": 6},
    ],
)
def test_update_returns_its_declared_metrics(overrides):
    agent, replay = make_agent(**overrides)
    for step in range(1, 3):
        metrics = agent.update(replay, step)
        assert set(metrics) == set(agent.metrics)
        assert all(np.isfinite(v) for v in metrics.values())


def test_act_shapes_bounds_and_deterministic_evaluation():
    agent, replay = make_agent(act_views="center")
    obs = replay.sample_transitions(1)["obs"][0]
    for sample_ in (True, False):
        a = agent.act(obs, sample=sample_)
        assert a.shape == (1,) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(agent.act(obs, sample=False), agent.act(obs, sample=False))


def test_state_dict_round_trip():
    agent, replay = make_agent(act_views="center")
    for step in range(1, 4):
        agent.update(replay, step)
    clone, _ = make_agent(act_views="center")
    clone.load_state_dict(agent.state_dict())
    obs = replay.sample_transitions(1)["obs"][0]
    np.testing.assert_array_equal(agent.act(obs, sample=False), clone.act(obs, sample=False))
    assert clone.log_alpha.item() == agent.log_alpha.item()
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
