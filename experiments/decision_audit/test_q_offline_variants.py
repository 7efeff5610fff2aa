"""experiments/decision_audit/q_offline_variants.py: the conservative (CQL) term and ensemble-pessimistic acting, by hand."""

import math
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from sarl_torchrl.modules.q_network import FEATURES_KEY
from sarl_torchrl.objectives import SemanticSoftQLoss

ROOT = Path(__file__).parents[2]
sys.path.insert(0, str(Path(__file__).parent))  # the study's scripts
sys.path.insert(0, str(ROOT / "tests"))  # the soft-Q loss test's batch and bias helpers
from q_offline_variants import ConservativeSoftQLoss, acting_values, parse  # noqa: E402
from test_soft_q_loss import batch, set_biases  # noqa: E402


def losses(T=1.0):
    def make(cls, **kw):
        torch.manual_seed(0)
        enc = TensorDictModule(nn.Identity(), in_keys=[("observation", "x")], out_keys=[FEATURES_KEY])
        head = TensorDictModule(nn.Linear(2, 3), in_keys=[FEATURES_KEY], out_keys=["action_value"])
        return cls(enc, head, num_qs=2, softmax_temp=T, gamma=0.5, critic_reduction="min", **kw)

    return make(SemanticSoftQLoss), make(ConservativeSoftQLoss, cql_weight=0.5)


def test_the_conservative_term_is_the_soft_maximum_over_the_stored_mask_minus_the_taken_value():
    plain, cql = losses(T=1.0)
    online, target = [[1.0, 2.0, 3.0], [3.0, 2.0, 5.0]], [[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]]
    for loss in (plain, cql):
        set_biases(loss, online=online, target=target)
    td = batch([0, 2], [0.25, 1.0], [False, True], [[True, False, True], [True, True, True]], b=2)
    td.set("action_mask", torch.tensor([[True, True, False], [False, True, True]]))  # the mask at s
    base, out = plain(td.clone())["loss_qvalue"], cql(td.clone())
    # member 0: s0 mask {0,1}, a=0: lse(1,2) - 1 ; s1 mask {1,2}, a=2: lse(2,3) - 3
    # member 1: s0: lse(3,2) - 3 ; s1: lse(2,5) - 5
    lse = lambda a, b: math.log(math.exp(a) + math.exp(b))  # noqa: E731
    gap = (lse(1, 2) - 1 + lse(2, 3) - 3 + lse(3, 2) - 3 + lse(2, 5) - 5) / 4
    assert out["cql_gap"].item() == pytest.approx(gap, rel=1e-5)
    assert out["loss_qvalue"].item() == pytest.approx(base.item() + 0.5 * gap, rel=1e-5)


def test_pessimistic_acting_is_the_mean_less_b_standard_deviations_and_b0_is_the_policy_values():
    plain, _ = losses()
    set_biases(plain, online=[[1.0, 2.0, 3.0], [3.0, 2.0, 7.0]], target=[[0.0] * 3, [0.0] * 3])
    td = TensorDict({"observation": {"x": torch.zeros(1, 2)}}, [1])
    assert acting_values(plain, 0.0) == plain.policy_values
    q = acting_values(plain, 1.0)(td)
    # two members: mean [2, 2, 5]; unbiased std |a - b| / sqrt(2) = [sqrt 2, 0, 2 sqrt 2]
    assert torch.allclose(q[0], torch.tensor([2 - 2**0.5, 2.0, 5 - 2 * 2**0.5]), atol=1e-5)


def test_variant_names():
    assert parse("run+pessimism=2", 10)["retrain"] is False and parse("run+pessimism=2", 10)["pessimism"] == 2.0
    spec = parse("cql=0.1+steps=5", 10)
    assert spec["retrain"] and spec["cql"] == 0.1 and spec["steps"] == 5
    with pytest.raises(SystemExit, match="changes training"):
        parse("run+cql=0.1", 10)
