"""benchmarks/reference_check.py without the reference code: its parameter copy and its
comparison, run on our agent against a second agent given the same weights, see no difference."""

from dataclasses import replace

import pytest
import torch
from conftest import load_script

from algorithms import ALGORITHMS

rc = load_script("benchmarks/reference_check.py")


@pytest.mark.parametrize("algo", ["drq", "rad"])
def test_our_agent_against_a_copy_of_itself_differs_nowhere(algo):
    torch.set_num_threads(1)
    cfg = replace(ALGORITHMS[algo].config(), **ALGORITHMS[algo].presets["debug"])
    agent, twin = (rc.our_agent(algo, cfg, 2, seed) for seed in (0, 1))
    inputs = rc.make_inputs(algo, cfg, 2, seed=0)
    rc.check_augmentations(algo, cfg, None, inputs)
    rc.check_trunk_cast(agent.nets.trunk, torch.as_tensor(inputs.batch["obs"][:, 0]))
    rc.float64_with_distinct_targets(agent.nets, seed=1)
    twin.nets.double()
    ours = dict(agent.nets.named_parameters())
    rc.copy_params(ours, dict(twin.nets.named_parameters()), {n: n for n in ours})

    rows = rc.compare(rc.run_ours(algo, agent, inputs), rc.run_ours(algo, twin, inputs))
    assert {"critic loss", "actor loss", "alpha loss", "target critic after the update"} <= {
        r.quantity for r in rows
    }
    assert [r for r in rows if r.rel != 0.0 or (r.max_abs or 0.0) != 0.0] == []
    assert all(r.ours != 0.0 for r in rows if r.quantity.endswith(" loss"))


def test_copy_params_and_names_by_id_refuse_bad_maps():
    src = {"a": torch.zeros(2), "b": torch.zeros(3)}
    with pytest.raises(ValueError, match="y is not mapped.*b is mapped to nothing"):
        rc.copy_params(src, {"x": torch.ones(2), "y": torch.ones(3)}, {"x": "a"})
    with pytest.raises(ValueError, match=r"y \(3,\) <- a \(2,\)"):
        rc.copy_params(src, {"x": torch.ones(2), "y": torch.ones(3)}, {"x": "b", "y": "a"})
    shared = torch.ones(2)
    assert len(rc.names_by_id({"x": shared, "y": shared}, {"x": "a", "y": "a"})) == 1
    with pytest.raises(ValueError, match="separate tensor"):
        rc.names_by_id({"x": torch.ones(2), "y": torch.ones(2)}, {"x": "a", "y": "a"})


# benchmarks/slac_reference_check.py: its weight copy, its runs and its comparison, on our
# latent model against a copy of itself (the port, toshikwa/slac.pytorch, is not needed).
src = load_script("benchmarks/slac_reference_check.py")


def _small_latent_model(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    return src.LatentModel(3, 1, 4, 8, 16, 32, 0.1**0.5).double()


def test_slac_check_our_model_against_a_copy_of_itself_differs_only_by_the_epsilon():
    torch.set_num_threads(1)
    model, twin = _small_latent_model(0), _small_latent_model(1)
    src.copy_params(
        dict(model.named_parameters()), dict(twin.named_parameters()), name_of=lambda n: n
    )
    batch = src.make_batch(2, 1, torch.float64, seed=0)
    ours, copy = src.run_ours(model, batch, 1), src.run_ours(twin, batch, 1)
    with src.port_epsilon():
        with_eps = src.run_ours(model, batch, 1)
    rows = {r.quantity: r for r in src.compare(ours, copy, with_eps)}
    assert len(rows) == 7 + len(src.GROUPS)
    assert all(r.rel == 0.0 for r in rows.values())
    assert rows["total loss"].ours == rows["total loss"].port != 0.0
    # the port's (std + 1e-8) reaches the log-likelihoods and nothing else
    for q in (
        "posterior z1 samples",
        "posterior z2 samples",
        "KL term",
        "d total / d z1_prior (6 tensors)",
    ):
        assert rows[q].aligned == 0.0
    for q in ("image term (-log p(x|z))", "reward term (-log p(r|z,a,z'))", "total loss"):
        assert 1e-9 < rows[q].aligned < 1e-6
    # another noise seed is seen
    other = {r.quantity: r for r in src.compare(src.run_ours(model, batch, 2), copy, with_eps)}
    assert other["posterior z1 samples"].rel > 1e-2


def test_slac_check_name_map_and_copy_refusals():
    ours = dict(_small_latent_model(0).named_parameters())
    assert {n.split(".")[0] for n in ours} == set(src.GROUPS)
    assert src.ours_name("encoder.net.8.bias") == "compressor.net.8.bias"
    assert src.ours_name("z2_posterior_init.net.0.weight") == "z2_first.net.0.weight"
    assert src.ours_name("z2_posterior.net.4.bias") == "z2_next.net.4.bias"
    assert src.ours_name("z1_posterior_init.net.2.weight") == "z1_first_posterior.net.2.weight"
    assert src.ours_name("z1_posterior.net.0.weight") == "z1_posterior.net.0.weight"
    src_params = {"a": torch.zeros(2), "b": torch.zeros(3)}
    with pytest.raises(ValueError, match="x <- x: no such.*b is mapped to nothing"):
        src.copy_params(src_params, {"a": torch.ones(2), "x": torch.ones(3)}, name_of=lambda n: n)
    with pytest.raises(ValueError, match=r"y \(3,\) <- a \(2,\)"):
        src.copy_params(
            src_params, {"x": torch.ones(2), "y": torch.ones(3)}, name_of={"x": "b", "y": "a"}.get
        )
