"""VLATransform: the VLA as a TorchRL transform, turning one prompt into a decision's base steps.

The prompt travels in the tensordict: the outer action (written by whoever chooses the prompt:
:class:`~sarl_torchrl.transforms.prompt_space.SemanticActionSpace` for SARL, the ICL-VLM baseline,
the prompt oracle) is the prompt *text* at ``"vla_prompt"`` (``NonTensor``, one string per env).
Methods that keep the prompt fixed (zero-shot, DSRL, Residual RL) give it once,
``VLATransform(vla, prompt=instruction)``. Nothing is shared by reference between the transform and
the prompt cache, so the cache can live in the learner's process while any number of env workers
run this transform.

One outer step (a *decision*) runs ``high_level_step`` base steps: the VLA is queried with the
prompt, its chunk is executed for ``policy_chunk_size`` base steps, then it is queried again with
fresh observations, and so on. Rewards are summed, each env stops at its first done (the
remaining base steps are not taken), the number of base steps used is reported at
``"base_steps"``, the prompt sent at ``"prompt"``, and the scene image is rendered once, at the
end of the decision (rendering is the CPU bottleneck), when ``render_image=True``.

How it sits in TorchRL: the inverse pass turns the prompt into the first base action; the base
env takes that step; :meth:`_step` then runs the rest of the decision through the parent env, so
transforms *after* this one (``StepCounter``, ``RewardSum``...) see one step per decision, and a
decision is never empty (a decision only starts from a non-done state). Prompts that
:func:`~sarl_torchrl.transforms.reset_home.is_reset_home` accepts are run by the auxiliary
:class:`~sarl_torchrl.transforms.reset_home.ResetHomeController`, not the VLA (in a batch, for
the envs that sent it, the others' prompts go to the VLA).

Batched (GPU-sim) envs step all sub-envs together; an env that is done keeps the outputs of the
step where it finished, and is given zero pose actions (holding its gripper) until the others
are done.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.data.vla.schema import IMAGE_KEY, STATE_KEY  # TorchRL's VLA vocabulary, one place
from torchrl.envs.transforms import Transform

from ..envs.maniskill import OBJECTS_KEY
from ..vla.base import NOISE_KEY, VLA, prompts_from, set_strings
from .reset_home import ResetHomeController, is_reset_home

#: The image rendered for the VLM only (at its own resolution; not an input of the Q-function, not stored in replay).
VLM_IMAGE_KEY = ("observation", "vlm_image")
_DONE_KEYS = ("done", "terminated", "truncated")
#: Base actions a caller wants executed at the start of the decision (see ``planned_chunk_key``).
PLANNED_CHUNK_KEY: NestedKey = "planned_chunk"
#: The prompt text the VLA is to follow this decision (the outer action of prompt-choosing methods).
VLA_PROMPT_KEY: NestedKey = "vla_prompt"


class VLATransform(Transform):
    """Prompt text -> VLA -> ``high_level_step`` base env steps.

    Args:
        vla: the low-level policy (:class:`~sarl_torchrl.vla.base.VLA`).
        prompt: a fixed prompt for every decision (zero-shot, DSRL, Residual RL). ``None``: the
            prompt is read from the input at ``vla_prompt_key`` at each decision, and the outer
            action spec is that ``NonTensor`` (a transform after this one, e.g. the semantic
            action space, may turn it into an index).
        high_level_step: base steps per decision.
        policy_chunk_size: base steps executed from each VLA chunk before re-querying (capped by
            the VLA's ``chunk_size``). ``None`` = the VLA's chunk size.
        render_image: render the scene image at each decision end and at reset, at ``image_key``
            (needs a :class:`~sarl_torchrl.envs.maniskill.ManiSkillEnv` with ``image="on_demand"``).
        image_key: where the rendered image goes: ``("observation", "image")`` (the Q-function's
            pixels), or :data:`VLM_IMAGE_KEY` for an image only the VLM reads.
        image_size: the side of the image written at ``image_key``: the render area-downsampled to it
            (the Q-function's 64 px from the 256-px frame perception reads). ``None``: as rendered.
        vlm_image_key: also write the render as it is there (a VLM that reads the full frame while
            ``image_key`` holds the Q-function's downsampled one); ``None``: not written.
        reset_home: the auxiliary controller for "reset to home" (``None`` disables routing;
            by default a :class:`ResetHomeController`).
        action_key, prompt_key, base_steps_key: keys of the base action, the prompt sent
            (written to the output for logging) and the base-step count.
        vla_prompt_key: where the prompt text is read (without a fixed ``prompt``).
        noise_key: if the input holds this key, it is passed to the VLA as its initial noise for
            every query of the decision (DSRL); otherwise the VLA samples its own.
        planned_chunk_key: if the input holds this key (``[*B, T, A]``, T <= ``high_level_step``),
            those T base actions are executed first instead of the VLA's first query (Residual RL
            executes the VLA's proposal plus its correction); later queries are the VLA's.
        on_base_step: optional ``callback(prompts, next_td)`` after every base step (videos).
        objects_key: where the VLA's object rows are read: the simulator's ``("observation", "objects")``,
            or :data:`~sarl_torchrl.envs.maniskill.PERCEIVED_KEY` (a camera-only run's perception).
        episode_seeded: a run seed; if set, each reset that carries an ``"episode_seed"`` (from an
            episode schedule) restarts the VLA's sampling generator from (this seed, the episode's
            seed), so an episode is the same whichever env worker plays it.

    With a fixed ``prompt`` the outer action spec is ``Categorical(1)`` ("the prompt"; its value
    is not read), so transforms that define their own continuous action (DSRL's noise, Residual
    RL's correction) can sit on top.
    """

    def __init__(
        self,
        vla: VLA,
        prompt: str | None = None,
        *,
        high_level_step: int,
        policy_chunk_size: int | None = None,
        render_image: bool = False,
        reset_home: ResetHomeController | None | bool = True,
        action_key: NestedKey = "action",
        prompt_key: NestedKey = "prompt",
        base_steps_key: NestedKey = "base_steps",
        vla_prompt_key: NestedKey = VLA_PROMPT_KEY,
        noise_key: NestedKey = NOISE_KEY,
        planned_chunk_key: NestedKey = PLANNED_CHUNK_KEY,
        on_base_step=None,
        episode_seeded: int | None = None,
        image_key: NestedKey = IMAGE_KEY,
        image_size: int | None = None,
        vlm_image_key: NestedKey | None = None,
        objects_key: NestedKey = OBJECTS_KEY,
    ):
        if high_level_step < 1:
            raise ValueError(f"high_level_step must be >= 1, got {high_level_step}")
        if prompt is not None and (not isinstance(prompt, str) or not prompt.strip()):
            raise ValueError(f"a fixed prompt must be a non-empty string, got {prompt!r}")
        chunk = vla.chunk_size if policy_chunk_size is None else int(policy_chunk_size)
        if chunk < 1:
            raise ValueError(f"policy_chunk_size must be >= 1, got {policy_chunk_size}")
        in_inv = [action_key] if prompt is not None else [vla_prompt_key]
        super().__init__(in_keys=[], out_keys=[base_steps_key, prompt_key], in_keys_inv=in_inv, out_keys_inv=[action_key])
        self.vla = vla
        self.prompt = prompt
        self.high_level_step = int(high_level_step)
        self.policy_chunk_size = min(chunk, vla.chunk_size)
        self.render_image = bool(render_image)
        self.image_key = image_key
        self.image_size = None if image_size is None else int(image_size)
        self.vlm_image_key = vlm_image_key
        self.reset_home = ResetHomeController() if reset_home is True else (reset_home or None)
        self.action_key, self.prompt_key, self.base_steps_key, self.noise_key = action_key, prompt_key, base_steps_key, noise_key
        self.vla_prompt_key = vla_prompt_key
        self.planned_chunk_key = planned_chunk_key
        self.objects_key = objects_key
        self._decision: dict | None = None
        self._bounds: tuple[torch.Tensor, torch.Tensor] | None = None
        self.num_vla_queries = 0
        self.on_base_step = on_base_step
        self.episode_seeded = None if episode_seeded is None else int(episode_seeded)

    # ------------------------------------------------------------------------- helpers
    @property
    def base(self):
        return base_env_of(self)

    def _flat(self, td: TensorDictBase):
        state, objects = td.get(STATE_KEY), td.get(self.objects_key, None)
        batch = state.shape[:-1]
        b = int(batch.numel())
        return batch, b, state.reshape(b, -1), None if objects is None else objects.reshape(b, *objects.shape[-2:])

    def _action_bounds(self, device) -> tuple[torch.Tensor, torch.Tensor]:
        """The base env's action box as ``[E, 1, A]`` (E = 1, or one box per env), read once
        (walking the parent chain is not free); it broadcasts over a chunk ``[B, T, A]``."""
        if self._bounds is None:
            space = self.base.full_action_spec[self.action_key].space
            a = space.low.shape[-1]
            self._bounds = (space.low.reshape(-1, 1, a), space.high.reshape(-1, 1, a))
        return self._bounds[0].to(device), self._bounds[1].to(device)

    def _query(self, td: TensorDictBase) -> torch.Tensor:
        """A chunk ``[*B, every, A]`` for the current decision's prompts from observation ``td``."""
        batch, b, state, objects = self._flat(td)
        d = self._decision
        chunk = None
        for source, idx in d["routes"]:
            sub = torch.as_tensor(idx, dtype=torch.long)
            prompts = [d["prompts"][i] for i in idx]
            # A VLA that does not read object rows is not given them (no privileged state by accident).
            objs = None if objects is None or not getattr(source, "needs_objects", True) else objects[sub]
            if source is self.reset_home:  # per-env state (home pose, PID terms): it needs to know which envs
                c = source.act(state[sub], objs, prompts, envs=sub)
            else:
                noise = None if d["noise"] is None else d["noise"][sub]
                inputs = {
                    k: ({c: f[sub] for c, f in v.items()} if isinstance(v, dict) else v[sub])
                    for k, v in vla_inputs(source, lambda: self.base, b).items()
                }
                c = source.act(state[sub], objs, prompts, noise=noise, **inputs)
            c = c[:, : self._every]
            if chunk is None:
                chunk = torch.zeros(b, self._every, c.shape[-1], device=c.device)
            chunk[sub] = c
        self.num_vla_queries += 1
        chunk = chunk.clamp(*self._action_bounds(chunk.device))
        return chunk.reshape(*batch, *chunk.shape[1:])

    # ---------------------------------------------------------------------- inverse pass
    def prompts_of(self, tensordict: TensorDictBase) -> list[str]:
        """The decision's prompt per env: the fixed one, or the text at ``vla_prompt_key``."""
        b = int(tensordict.get(STATE_KEY).shape[:-1].numel())
        if self.prompt is not None:
            return [self.prompt] * b
        text = tensordict.get(self.vla_prompt_key, None)
        if text is None:
            raise KeyError(
                f"VLATransform: no prompt at {self.vla_prompt_key!r}: write the prompt text there "
                "(a SemanticActionSpace after this transform does), or give VLATransform(prompt=...)"
            )
        prompts = prompts_from(text, b)
        empty = [i for i, p in enumerate(prompts) if not p or not p.strip()]
        if empty:
            raise ValueError(f"VLATransform: empty prompt for env(s) {empty}")
        return prompts

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        prompts = self.prompts_of(tensordict)
        home = [i for i, p in enumerate(prompts) if self.reset_home is not None and is_reset_home(p)]
        rest = [i for i in range(len(prompts)) if i not in home]
        routes = ([(self.vla, rest)] if rest else []) + ([(self.reset_home, home)] if home else [])
        noise = tensordict.get(self.noise_key, None)
        if noise is not None:
            batch_ndim = tensordict.get(STATE_KEY).ndim - 1
            noise = noise.reshape(len(prompts), *noise.shape[batch_ndim:])
        self._decision = {"prompts": prompts, "routes": routes, "noise": noise}
        self.vla.reset()
        if self.reset_home is not None:
            self.reset_home.reset()
        # Re-query after policy_chunk_size base steps, or every step if a source is closed-loop.
        self._every = min([self.policy_chunk_size] + [source.chunk_size for source, _ in routes])
        planned = tensordict.get(self.planned_chunk_key, None)
        if planned is None:
            self._chunk = self._query(tensordict)
        else:
            if planned.ndim < 2 or planned.shape[-2] > self.high_level_step or planned.shape[-2] < 1:
                raise ValueError(
                    f"planned chunk must be [*B, T, A] with 1 <= T <= high_level_step={self.high_level_step}, "
                    f"got {tuple(planned.shape)}"
                )
            flat = planned.reshape(-1, *planned.shape[-2:])
            self._chunk = flat.clamp(*self._action_bounds(planned.device)).reshape(planned.shape)
        tensordict.set(self.action_key, self._chunk[..., 0, :])
        return tensordict

    # ------------------------------------------------------------------------- forward
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._decision is None:
            raise RuntimeError("VLATransform._step without a decision (inverse pass not run)")
        parent = self.parent
        shape = next_tensordict.batch_size
        done = next_tensordict.get("done").clone()
        reward = next_tensordict.get("reward").clone()
        steps = torch.ones(done.shape, dtype=torch.long, device=done.device)
        final = next_tensordict.copy()
        cur = next_tensordict
        if self.on_base_step is not None:
            self.on_base_step(self._decision["prompts"], next_tensordict)
        k = 1
        for _ in range(1, self.high_level_step):
            if bool(done.all()):
                break
            if k >= self._chunk.shape[-2]:
                self._chunk, k = self._query(cur), 0
            a = self._chunk[..., k, :].clone()
            k += 1
            if bool(done.any()):
                a[..., :6] = torch.where(done, torch.zeros_like(a[..., :6]), a[..., :6])
            step_in = cur.exclude("reward", *_DONE_KEYS).set(self.action_key, a)
            out = parent.step(step_in).get("next")
            active = ~done
            reward = reward + torch.where(active, out.get("reward"), torch.zeros_like(reward))
            steps = steps + active.long()
            if len(shape) == 0:
                final = out
            else:
                final = _merge(final, out, active.reshape(shape))
            done = done | out.get("done")
            cur = out
            if self.on_base_step is not None:
                self.on_base_step(self._decision["prompts"], out)
        next_tensordict.update(final.exclude("reward"))
        next_tensordict.set("reward", reward)
        next_tensordict.set(self.base_steps_key, steps)
        set_strings(next_tensordict, self.prompt_key, self._decision["prompts"])
        if self.render_image:
            self._write_images(next_tensordict)
        self._decision = None
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = tensordict_reset.batch_size
        mask = None if tensordict is None else tensordict.get("_reset", None)
        self.vla.reset(None if mask is None else mask.reshape(-1))
        if self.episode_seeded is not None and shape.numel() == 1 and "episode_seed" in tensordict_reset.keys():
            # The VLA's sampling stream restarts from (run seed, episode seed): an episode is the
            # same whichever worker plays it and whatever that worker played before.
            ep_seed = int(tensordict_reset.get("episode_seed").reshape(-1)[0])
            if ep_seed >= 0 and self.vla.get_rng_state() is not None:
                s = int(np.random.SeedSequence([self.episode_seeded, ep_seed]).generate_state(1)[0])
                self.vla.set_rng_state(torch.Generator().manual_seed(s).get_state())
        if self.reset_home is not None:
            self.reset_home.set_home(tensordict_reset.get(STATE_KEY), None if mask is None else mask.reshape(-1))
        tensordict_reset.set(self.base_steps_key, torch.zeros((*shape, 1), dtype=torch.long, device=tensordict_reset.device))
        set_strings(tensordict_reset, self.prompt_key, [""] * int(shape.numel()))
        if self.prompt is None:
            # "No prompt yet" (sending it is an error): batched envs (SerialEnv / ParallelEnv)
            # expect every NonTensor key of the specs, actions included, in a reset's output.
            set_strings(tensordict_reset, self.vla_prompt_key, [""] * int(shape.numel()))
        if self.render_image:
            self._write_images(tensordict_reset)
        return tensordict_reset

    def _write_images(self, td: TensorDictBase) -> None:
        frame = self.base.render_image()
        if self.vlm_image_key is not None:
            td.set(self.vlm_image_key, frame)
        td.set(self.image_key, downsample(frame, self.image_size))

    # --------------------------------------------------------------------------- specs
    def transform_input_spec(self, input_spec: Composite) -> Composite:
        input_spec = input_spec.clone()
        key = ("full_action_spec", *_tuple(self.action_key))
        old = input_spec[key]
        batch = old.shape[:-1]
        if self.prompt is not None:
            input_spec[key] = Categorical(1, shape=batch, device=old.device)
        else:
            del input_spec[key]
            input_spec[("full_action_spec", *_tuple(self.vla_prompt_key))] = NonTensor(
                shape=batch, example_data="a prompt", device=old.device
            )
        return input_spec

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape, dev = observation_spec.shape, observation_spec.device
        observation_spec[self.base_steps_key] = Unbounded((*shape, 1), dtype=torch.long, device=dev)
        observation_spec[self.prompt_key] = NonTensor(shape=shape, example_data=self.prompt or "a prompt", device=dev)
        if self.render_image:
            base = self.base
            if not hasattr(base, "image_spec"):
                raise TypeError("render_image=True needs a ManiSkillEnv base env (image='on_demand')")
            spec = base.image_spec
            if self.vlm_image_key is not None:
                observation_spec[self.vlm_image_key] = spec
            if self.image_size is not None:
                spec = Bounded(0, 255, shape=(*spec.shape[:-2], self.image_size, self.image_size), dtype=torch.uint8, device=dev)
            observation_spec[self.image_key] = spec
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(vla={type(self.vla).__name__}, prompt={self.prompt!r}, "
            f"high_level_step={self.high_level_step}, policy_chunk_size={self.policy_chunk_size})"
        )


def downsample(image: torch.Tensor, side: int | None) -> torch.Tensor:
    """uint8 ``[*B, 3, H, W]`` area-averaged to ``[*B, 3, side, side]`` (rounded); as it is when ``side`` is None
    or already its size. A 256-px frame to 64 px averages each 4x4 block: what a camera binning its pixels gives."""
    if side is None or tuple(image.shape[-2:]) == (side, side):
        return image
    if image.shape[-2] < side or image.shape[-1] < side:
        raise ValueError(f"cannot downsample a {tuple(image.shape[-2:])} image to {side} px: render at least that size")
    flat = image.reshape(-1, *image.shape[-3:]).float()
    out = torch.nn.functional.interpolate(flat, size=(side, side), mode="area").round().clamp(0, 255).to(torch.uint8)
    return out.reshape(*image.shape[:-2], side, side)


def vla_inputs(vla: VLA, base, batch: int) -> dict:
    """What ``vla`` declared it reads beyond proprio and object rows, read from the env ``base``
    now (at every query, so a pixel VLA sees the scene it acts in): ``images`` for its
    ``cameras``, ``qpos`` when it ``reads_joints``. Flat batch ``batch``. ``base`` may be a
    zero-argument function returning the env: a VLA that declares nothing then costs no lookup
    (the transforms call this at every query)."""
    inputs = {}
    cams = tuple(getattr(vla, "cameras", ()))
    joints = bool(getattr(vla, "reads_joints", False))
    if not cams and not joints:
        return inputs
    if not hasattr(base, "render_cameras"):
        base = base()
    if cams:
        frames = base.render_cameras(cams)
        inputs["images"] = {c: f.reshape(batch, *f.shape[-3:]) for c, f in frames.items()}
    if joints:
        inputs["qpos"] = base.joint_positions().reshape(batch, -1)
    return inputs


def base_env_of(transform: Transform):
    """The innermost env under ``transform``'s parent (the ManiSkillEnv, through nested TransformedEnvs)."""
    env = transform.parent
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


def _tuple(key: NestedKey) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


def _merge(final: TensorDictBase, out: TensorDictBase, active: torch.Tensor) -> TensorDictBase:
    """Per env: take ``out`` where active, keep ``final`` elsewhere (tensor leaves only)."""
    merged = final.copy()
    for key in out.keys(True, True):
        v = out.get(key)
        if not isinstance(v, torch.Tensor):
            continue
        old = final.get(key, None)
        if old is None:
            merged.set(key, v)
            continue
        m = active.reshape(*active.shape, *([1] * (v.ndim - active.ndim)))
        merged.set(key, torch.where(m, v, old))
    return merged
