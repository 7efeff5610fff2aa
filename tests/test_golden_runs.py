"""Short runs of every method equal the ones recorded before the recipes' refactor, byte for byte.

Each method trains (or, for ICL-VLM, plays) a few episodes on PlaceCube with FlowVLA: past
learning's start and through an evaluation. ``tests/golden/<method>/`` holds the ``episodes.csv``
and ``evals.csv`` the command in ``tests/golden/README.md`` wrote on the recorded commit; a
change that alters any row of them changes a number the results depend on, and fails here.
Wall-time columns are the only ones left out.
"""

import csv
from pathlib import Path

import pytest
import torch

from sarl_torchrl.cli import main

GOLDEN = Path(__file__).parent / "golden"
COMMON = [
    "task=SARL-PlaceCubeOnPlate-v2",
    "seed=0",
    "vla=flow",
    "train.num_episodes=4",
    "train.learning_starts=2",
    "train.multi_grad_step=2",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=8",
    "eval.eval_every=4",
    "eval.num_evaluations=2",
    "logger.wandb=false",
    "video.enabled=false",
    "threads=1",
]
# The steering baselines as recorded: stock SAC (min over critics, entropy backed up), nn.Linear heads,
# a uniform warm-up and evaluation at the policy's mode (their defaults until DSRL's authors' choices
# became the method configs' defaults, 2026-12-25): the rows prove the new settings left these unchanged.
STEERING_AS_RECORDED = [
    "sac.critic_reduction=min",
    "sac.backup_entropy=true",
    "sac.actor_head_init=default",
    "train.warmup=uniform",
    "eval.deterministic=true",
]
RUNS = {
    "sarl": ["method=sarl", "eval.vlm_free=true"],
    "dsrl": ["method=dsrl", *STEERING_AS_RECORDED],
    "residual": ["method=residual", *STEERING_AS_RECORDED],
    "icl_vlm": ["method=icl_vlm"],
}
WALL = ("wall_time_s",)


def golden_args(method: str) -> list[str]:
    return ["train", *RUNS[method], *COMMON]


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in WALL} for r in csv.DictReader(f)]


@pytest.mark.skipif(
    torch.backends.cpu.get_cpu_capability() != "AVX2", reason="recorded with torch's x86 kernels at AVX2 (sarl_torchrl.CPU_ISA)"
)
@pytest.mark.parametrize("method", list(RUNS))
def test_a_short_run_equals_its_golden_rows(method, tmp_path):
    assert main([*golden_args(method), f"out={tmp_path}"]) == 0
    files = sorted(p.name for p in (GOLDEN / method).glob("*.csv"))
    assert "episodes.csv" in files, files
    for name in files:
        assert _rows(tmp_path / name) == _rows(GOLDEN / method / name), f"{method}/{name}"
