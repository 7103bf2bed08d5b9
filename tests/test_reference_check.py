"""benchmarks/reference_check.py without the reference code: its parameter copy and its
comparison, run on our agent against a second agent given the same weights, see no difference."""

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from algorithms import ALGORITHMS

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location(
    "reference_check", ROOT / "benchmarks" / "reference_check.py"
)
rc = importlib.util.module_from_spec(_spec)
sys.modules["reference_check"] = rc
_spec.loader.exec_module(rc)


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
