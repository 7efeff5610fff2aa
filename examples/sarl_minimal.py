"""SARL from TorchRL parts, in one short script: no recipe, no config system.

    python examples/sarl_minimal.py [--task SARL-PlaceCubeOnPlate-v2] [--episodes 30] [--warmup 10]

env -> VLATransform (the VLA turns a prompt into base actions) -> SemanticActionSpace (prompt
cache, the VLM's candidates, the action mask) -> TorchRL Collector (one decision per batch) ->
TensorDictReplayBuffer (each transition keeps its next state's mask) -> SemanticSoftQLoss
(discrete soft Q over the cache) with Adam and SoftUpdate. The recipe behind ``sarl train``
(:mod:`sarl_torchrl.recipes.sarl`) adds the paper's schedule, evaluation in isolation,
checkpoints and many env workers around the same parts.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ActionMask, Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.objectives import SoftUpdate

from sarl_torchrl.data import transition
from sarl_torchrl.envs.maniskill import OBJECTS_KEY, ManiSkillEnv
from sarl_torchrl.modules import BoltzmannActor, make_semantic_q
from sarl_torchrl.objectives import SemanticSoftQLoss
from sarl_torchrl.transforms.prompt_space import SemanticActionSpace
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.flow import FlowVLA
from sarl_torchrl.vlm.scripted import SceneVLM

CACHE_SIZE, CANDIDATES, TEMPERATURE = 32, 4, 0.03


def make_env(task: str, seed: int) -> TransformedEnv:
    base = ManiSkillEnv(task)
    base.set_seed(seed)
    vla = FlowVLA.load(seed=seed)  # the shipped checkpoint; any sarl_torchrl VLA works here
    space = SemanticActionSpace(SceneVLM(seed=seed), [""] * CACHE_SIZE, base.instruction, max_candidates=CANDIDATES)
    return TransformedEnv(
        base,
        Compose(
            VLATransform(vla, high_level_step=60, policy_chunk_size=5),  # reads the prompt text at "vla_prompt"
            space,  # slot index -> prompt text; next candidates
            ActionMask(),
            StepCounter(),
            RewardSum(),
        ),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="SARL-PlaceCubeOnPlate-v2")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=10, help="episodes collected before the first gradient step")
    ap.add_argument("--utd", type=int, default=5, help="gradient steps per new decision")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.manual_seed(a.seed)
    env = make_env(a.task, a.seed)
    horizon = -(-env.base_env.max_episode_steps // 60)  # decisions per episode

    # Q(s, .) over the cache: an ensemble of 2 critics, reduced by min in the target.
    encoder, head = make_semantic_q(CACHE_SIZE, obs="state", num_objects=env.observation_spec[OBJECTS_KEY].shape[-2])
    loss = SemanticSoftQLoss(encoder, head, num_qs=2, softmax_temp=TEMPERATURE, gamma=1 - 1 / horizon)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    target_update = SoftUpdate(loss, tau=0.005)
    actor = BoltzmannActor(loss.policy_values, TEMPERATURE)  # softmax(Q / T) over the candidate mask
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=64)

    collector = Collector(
        env,
        actor,
        frames_per_batch=1,
        total_frames=-1,
        use_buffers=False,
        trust_policy=True,
        auto_register_policy_transforms=False,
    )
    episodes, successes, decisions = 0, [], 0
    for batch in collector:
        step = batch.reshape(-1)[0]
        rb.extend(transition(step, "policy").unsqueeze(0))  # s, slot, mask, r, s', next mask
        decisions += 1
        if episodes >= a.warmup:
            for _ in range(a.utd):
                out = loss(rb.sample())
                optim.zero_grad()
                out["loss_qvalue"].backward()
                optim.step()
                target_update.step()
        if bool(step["next", "done"]):
            episodes += 1
            successes.append(bool(step["next", "success"]))
            recent = successes[-10:]
            print(
                f"episode {episodes:3d}  success {int(successes[-1])}  last-10 {sum(recent) / len(recent):.0%}  "
                f"prompt {step['next', 'prompt']!r}  cache {space_of(env).filled}/{CACHE_SIZE}",
                flush=True,
            )
            if episodes >= a.episodes:
                break
    collector.shutdown()
    print(
        f"done: {episodes} episodes, {decisions} decisions, {len(rb)} transitions, success {sum(successes) / len(successes):.0%}"
    )
    return 0


def space_of(env) -> SemanticActionSpace:
    return next(t for t in env.transform if isinstance(t, SemanticActionSpace))


if __name__ == "__main__":
    raise SystemExit(main())
