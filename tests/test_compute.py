"""How networks compute (algorithms/common/compute.py) and what an update asks of the device:
bf16 autocast with fp32 outside the networks, channels-last weights, compiled networks,
updates that never read a value back from the device, batches staged on the agent's device,
acting under inference mode."""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import load_script
from torch.utils._python_dispatch import TorchDispatchMode

from algorithms.common import compute
from algorithms.common.pixel_sac import PixelSACNets
from harness.config import resolve

update_time = load_script("benchmarks/update_time.py")

ALGOS = ["drq", "rad", "pisac", "slac", "smuco"]
DEBUG_RUN = ("run", "--algo", "drq", "--task", "dmc/cartpole-swingup", "--preset", "debug")
CPU = torch.device("cpu")


def debug_agent(algo: str, **overrides):
    """The algorithm's `debug` agent on a replay of random cartpole frames."""
    cfg = resolve(algo, "dmc/cartpole-swingup", 0, "debug", overrides=overrides)
    replay, obs_shape, action_dim = update_time.random_replay(cfg, "dmc/cartpole-swingup", 2)
    torch.manual_seed(0)
    return update_time.make_agent(cfg, obs_shape, action_dim, CPU), replay


def tensors_of(out) -> list[torch.Tensor]:
    """The tensors in a network's output: tensors, tuples, lists, dicts, dataclasses."""
    if torch.is_tensor(out):
        return [out]
    if isinstance(out, (tuple, list)):
        return [t for o in out for t in tensors_of(o)]
    if isinstance(out, dict):
        return [t for o in out.values() for t in tensors_of(o)]
    if dataclasses.is_dataclass(out):
        return [t for f in dataclasses.fields(out) for t in tensors_of(getattr(out, f.name))]
    return []


class NetworkOps(TorchDispatchMode):
    """Records the aten ops called inside the forward passes of `nets` (hooks mark them),
    each with the dtypes of its tensor outputs."""

    def __init__(self, nets) -> None:
        super().__init__()
        self.calls: list[tuple[str, tuple]] = []
        self.depth = 0
        for net in nets:
            net.register_forward_pre_hook(lambda m, a: setattr(self, "depth", self.depth + 1))
            net.register_forward_hook(lambda m, a, o: setattr(self, "depth", self.depth - 1))

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if self.depth > 0:
            flat = out if isinstance(out, (tuple, list)) else (out,)
            dtypes = tuple(o.dtype for o in flat if isinstance(o, torch.Tensor))
            self.calls.append((func.overloadpacket.__name__, dtypes))
        return out


def test_the_networks_of_an_agent_are_its_modules_children():
    agent, _ = debug_agent("drq")
    nets: PixelSACNets = agent.nets
    expected = [
        nets.trunk,
        nets.critic_head,
        nets.critic,
        nets.actor_head,
        nets.actor,
        nets.target_trunk,
        nets.target_head,
        nets.target_critic,
    ]
    assert [id(n) for n in compute.networks(agent)] == [id(n) for n in expected]


@pytest.mark.parametrize("algo", ALGOS)
def test_every_weight_belongs_to_a_network(algo):
    """bf16 and compile reach every weight matrix and conv kernel of every algorithm."""
    agent, _ = debug_agent(algo)
    covered = {id(p) for net in compute.networks(agent) for p in net.parameters()}
    for value in vars(agent).values():
        if isinstance(value, torch.nn.Module):
            for name, p in value.named_parameters():
                if p.dim() >= 2:
                    assert id(p) in covered, f"{algo}: {name} is in no network"


@pytest.mark.parametrize("algo", ALGOS)
def test_bf16_runs_convs_and_matmuls_in_bf16_and_keeps_the_rest_fp32(algo):
    agent, replay = debug_agent(algo)
    nets = compute.networks(agent)
    compute.autocast_networks(nets, "cpu")  # emulated here: checked for what, not how fast
    outputs = []
    for net in nets:
        net.register_forward_hook(lambda m, a, out: outputs.append(out))
    ops = NetworkOps(nets)
    with ops:
        if hasattr(agent, "pretrain") and getattr(agent.cfg, "pretrain_updates", 0):
            agent.pretrain(replay, 0)
        metrics = agent.update(replay, 2)
    heavy = [d for name, d in ops.calls if name in ("convolution", "addmm", "mm", "bmm")]
    assert heavy and all(d == (torch.bfloat16,) for d in heavy)
    flat = [t for out in outputs for t in tensors_of(out)]
    assert flat and all(t.dtype == torch.float32 for t in flat if t.is_floating_point())
    assert all(torch.as_tensor(v).dtype in (torch.float32, torch.float64) for v in metrics.values())
    assert all(np.isfinite(float(v)) for v in metrics.values())
    for value in vars(agent).values():
        if isinstance(value, torch.nn.Module):
            assert all(p.dtype == torch.float32 for p in value.parameters())
        if isinstance(value, torch.optim.Optimizer):
            for state in value.state.values():
                assert all(t.dtype == torch.float32 for t in state.values() if t.dim() > 0)


def test_precision_is_checked_against_the_device(cli, tmp_path):
    """Where the CPU has no native bf16 (AVX-512 BF16 or AMX), `--set precision=bf16` is one
    line naming what is missing, exit 2, nothing written; where it has, the check passes."""
    with pytest.raises(ValueError, match=r"precision='fp16'; valid: fp32, bf16"):
        compute.check_precision("fp16", CPU)
    if compute.bf16_support(CPU) is None:
        compute.check_precision("bf16", CPU)
        return
    with pytest.raises(ValueError, match="precision=bf16 on cpu: .*; valid here: fp32"):
        compute.check_precision("bf16", CPU)
    out = tmp_path / "runs"
    p = cli(
        *DEBUG_RUN,
        "--set",
        "precision=bf16",
        "--out",
        str(out),
    )
    assert p.returncode == 2 and not out.exists()
    lines = p.stderr.strip().splitlines()
    assert (
        len(lines) == 1 and "precision=bf16 on cpu" in lines[0] and "valid here: fp32" in lines[0]
    )


@pytest.mark.parametrize("algo", ["drq", "smuco"])
def test_channels_last_stores_conv_weights_nhwc_and_keeps_the_update(algo):
    plain, replay = debug_agent(algo)
    nhwc, replay2 = debug_agent(algo, channels_last="true")
    convs = [
        m
        for net in compute.networks(nhwc)
        for m in net.modules()
        if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d))
    ]
    assert convs and all(m.weight.is_contiguous(memory_format=torch.channels_last) for m in convs)
    torch.manual_seed(1)
    a = plain.update(replay, 2)
    torch.manual_seed(1)
    b = nhwc.update(replay2, 2)
    for key in a:
        assert float(b[key]) == pytest.approx(float(a[key]), rel=1e-4, abs=1e-6), key


def test_compiled_networks_give_the_same_update():
    plain, replay = debug_agent("rad")
    compiled, replay2 = debug_agent("rad", compile="true")
    for step in (1, 2):
        torch.manual_seed(step)
        a = plain.update(replay, step)
        torch.manual_seed(step)
        b = compiled.update(replay2, step)
        for key in a:
            assert float(b[key]) == pytest.approx(float(a[key]), rel=1e-4, abs=1e-6), key


@pytest.mark.parametrize("algo", ALGOS)
def test_an_update_keeps_to_the_agents_device_and_never_reads_from_it(algo):
    """The agent on PyTorch's meta device, where tensors have shapes but no values: an
    update (and a pretraining update) that read a value back (.item(), bool(tensor),
    .tolist(), .cpu()) or met a tensor made on the host would raise. On a GPU each of those
    would make the host wait for the queued kernels, or copy per step; the batch is the one
    copy, staged by the replay. Its metrics come back as 0-d tensors on the device."""
    cfg = resolve(algo, "dmc/cartpole-swingup", 0, "debug")
    replay, obs_shape, action_dim = update_time.random_replay(cfg, "dmc/cartpole-swingup", 2)
    meta = torch.device("meta")
    agent = update_time.make_agent(cfg, obs_shape, action_dim, meta)
    if getattr(cfg.agent, "pretrain_updates", 0):
        metrics = agent.pretrain(replay, 0)
        assert all(v.device == meta for v in metrics.values())
    for step in (1, 2, 3):
        metrics = agent.update(replay, step)
    assert set(metrics) <= set(agent.metrics) and metrics
    assert all(torch.is_tensor(v) and v.device == meta and v.dim() == 0 for v in metrics.values())
    assert not any(v.requires_grad for v in metrics.values())


def test_the_replay_stages_a_batch_as_tensors_on_the_device():
    _, replay = debug_agent("drq")
    state = replay.rng.bit_generator.state
    plain = replay.sample_sequences(4, 3)
    replay.rng.bit_generator.state = state
    staged = replay.sample_sequences(4, 3, CPU)
    for key, array in plain.items():
        assert isinstance(staged[key], torch.Tensor) and staged[key].device == CPU
        np.testing.assert_array_equal(staged[key].numpy(), array)
    assert isinstance(replay.sample_transitions(2, CPU)["next_obs"], torch.Tensor)


@pytest.mark.parametrize("algo", ["drq", "slac"])
def test_acting_under_inference_mode_gives_the_same_actions(algo):
    agent, replay = debug_agent(algo)
    obs = replay.sample_transitions(1)["obs"][0]
    kwargs = {"first": True, "prev_action": np.zeros(1, np.float32)} if algo == "slac" else {}
    plain = agent.act(obs, sample=False, **kwargs)
    with torch.inference_mode():
        inside = agent.act(obs, sample=False, **kwargs)
    np.testing.assert_array_equal(plain, inside)
    agent.update(replay, 2)  # training goes on after acting in inference mode


def test_device_cuda_without_a_gpu_is_one_line_and_writes_nothing(cli, tmp_path):
    out = tmp_path / "runs"
    p = cli(
        *DEBUG_RUN,
        "--device",
        "cuda",
        "--frames",
        "1000",
        "--out",
        str(out),
    )
    if torch.cuda.is_available():  # a GPU machine trains the run
        assert p.returncode == 0, p.stderr
        return
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and not out.exists()
    assert (
        len(lines) == 1
        and "--device cuda" in lines[0]
        and "valid choices here: auto, cpu" in lines[0]
    )
