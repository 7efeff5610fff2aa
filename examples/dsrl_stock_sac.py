"""DSRL with TorchRL's stock SACLoss: steer a flow VLA through its initial noise, in one short script.

    python examples/dsrl_stock_sac.py [--task SARL-PlaceCubeOnPlate-v2] [--episodes 20] [--warmup 5]

env -> VLATransform (fixed prompt: the task instruction) -> DSRLNoise (the SAC action, in
[-1, 1]^d, becomes the VLA's initial noise) -> TorchRL Collector -> TensorDictReplayBuffer ->
``torchrl.objectives.SACLoss`` with Adam and SoftUpdate. Nothing here is ours but the env, the
VLA and the two transforms; ``sarl train method=dsrl`` is the same around the paper's schedule.
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.objectives import SACLoss, SoftUpdate

from sarl_torchrl.envs.maniskill import OBJECTS_KEY, ManiSkillEnv
from sarl_torchrl.modules.sac import make_sac_modules
from sarl_torchrl.transforms.noise import DSRLNoise
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA

KEEP = [
    ("observation", "state"),
    ("observation", "objects"),
    "action",
    ("next", "observation", "state"),
    ("next", "observation", "objects"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="SARL-PlaceCubeOnPlate-v2")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=5, help="episodes of uniform random noise first")
    ap.add_argument("--utd", type=int, default=4, help="gradient steps per new decision")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.manual_seed(a.seed)
    base = ManiSkillEnv(a.task)
    base.set_seed(a.seed)
    vla = FlowVLA.load(seed=a.seed)
    env = TransformedEnv(
        base,
        Compose(
            VLATransform(vla, base.instruction, high_level_step=10, policy_chunk_size=5),
            DSRLNoise(vla.noise_shape, mode="repeated"),  # one noise row repeated over the chunk (the paper's)
            StepCounter(),
            RewardSum(),
        ),
    )
    dim = env.action_spec.shape[-1]

    actor, qvalue = make_sac_modules(dim, obs="state", num_objects=env.observation_spec[OBJECTS_KEY].shape[-2])
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", target_entropy=-dim / 2, action_spec=env.action_spec)
    loss.make_value_estimator(gamma=0.99)
    optims = [
        torch.optim.Adam(list(p.flatten_keys().values()), lr=lr)
        for p, lr in ((loss.actor_network_params, 1e-4), (loss.qvalue_network_params, 3e-4))
    ]
    optims.append(torch.optim.Adam([loss.log_alpha], lr=3e-4))
    target_update = SoftUpdate(loss, tau=0.005)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=64)

    policy = WarmupThenActor(actor, env.action_spec)
    collector = Collector(
        env,
        policy,
        frames_per_batch=1,
        total_frames=-1,
        use_buffers=False,
        trust_policy=True,
        auto_register_policy_transforms=False,
    )
    episodes, successes = 0, []
    for batch in collector:
        step = batch.reshape(-1)[0]
        rb.extend(step.select(*KEEP).unsqueeze(0))
        if episodes >= a.warmup:
            for _ in range(a.utd):
                out = loss(rb.sample())
                for opt in optims:
                    opt.zero_grad()
                (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
                for opt in optims:
                    opt.step()
                target_update.step()
        if bool(step["next", "done"]):
            episodes += 1
            successes.append(bool(step["next", "success"]))
            print(
                f"episode {episodes:3d}  success {int(successes[-1])}  alpha {float(loss.log_alpha.detach().exp()):.3f}",
                flush=True,
            )
            policy.warm = episodes < a.warmup
            if episodes >= a.episodes:
                break
    collector.shutdown()
    print(f"done: {episodes} episodes, {len(rb)} transitions, success {sum(successes) / len(successes):.0%}")
    return 0


class WarmupThenActor(TensorDictModuleBase):
    """Uniform random noise while ``warm``, then the SAC actor (sampling; greedy under DETERMINISTIC)."""

    def __init__(self, actor, action_spec):
        super().__init__()
        self.actor, self.action_spec, self.warm = actor, action_spec, True
        self.in_keys, self.out_keys = actor.in_keys, ["action"]

    def forward(self, td):
        if self.warm:
            td.set("action", self.action_spec.rand())
            return td
        return self.actor(td)


if __name__ == "__main__":
    raise SystemExit(main())
