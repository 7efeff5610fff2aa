"""PerceptionTransform: the object rows a real robot has, estimated from its scene camera's RGB-D.

It sits directly on the :class:`~sarl_torchrl.envs.maniskill.ManiSkillEnv`, under the VLA transform,
so it sees every base step. At each reset and every ``every`` base steps after it (a decision's
length: one frame per decision; the VLA's query period: one per query) it renders the scene camera
(RGB and depth) and perceives (:func:`~sarl_torchrl.perception.perceive_rgbd`); on the base steps in
between it tracks with proprio (:class:`~sarl_torchrl.perception.tracker.ObjectTracker`: the held
object moves with the hand). A decision only ends early when its episode does, so frames fall on
decision starts exactly; while a declared object has not been seen yet (the arm hides it at
reset), the next frame comes at the next VLA query (``retry``) instead. It writes ``[*B, N, 12]`` rows at :data:`PERCEIVED_KEY`, one per object the
task declares (``OBJECTS``), in the order of the privileged ``("observation", "objects")``.

What it reads: the rendered frame, the camera's calibration, proprio at ``("observation", "state")``
and the task's declared objects. Never the simulator's object poses, actor ids or segmentation.
"""

from __future__ import annotations

import time

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.data.vla.schema import STATE_KEY
from torchrl.envs.transforms import Transform

from ..envs.maniskill import PERCEIVED_KEY
from ..envs.tasks import objects as O
from ..perception import perceive_rgbd
from ..perception.tracker import ObjectTracker
from .vla import base_env_of


class PerceptionTransform(Transform):
    """See the module docstring.

    Args:
        specs: the task's declared objects (``ManiSkillEnv.unwrapped.OBJECTS``).
        every: base steps between frames (>= 1).
        retry: base steps to the next frame while a declared object has not been seen yet (the VLA's
            query period: the arm hides an object at reset, and a decision's wait would act on a guess).
        camera: the scene camera.
        calibration: its :class:`~sarl_torchrl.perception.camera.Calibration` (the env's; default: SARL-Bench's scene camera).
        out_key: where the rows go.

    ``frames`` / ``render_s`` / ``perceive_s``: frames taken and the seconds they cost (run summaries report them).
    """

    def __init__(
        self, specs, every: int, retry: int | None = None, camera: str = "global", calibration=None, out_key=PERCEIVED_KEY
    ):
        if int(every) < 1 or (retry is not None and int(retry) < 1):
            raise ValueError(f"perception every and retry must be >= 1 base step, got {every}, {retry}")
        super().__init__(in_keys=[STATE_KEY], out_keys=[out_key])
        self.specs, self.every, self.camera, self.out_key = tuple(specs), int(every), str(camera), out_key
        self.calibration = calibration
        self.retry = min(int(retry), self.every) if retry is not None else self.every
        if not self.specs:
            raise ValueError("PerceptionTransform needs the task's declared objects (its OBJECTS)")
        self._trackers: list[ObjectTracker] = []
        self._since: list[int] = []
        self._wait: list[int] = []  # base steps from a frame to the next, per env
        self.frames, self.render_s, self.perceive_s = 0, 0.0, 0.0

    def _look(self, state: torch.Tensor, envs: list[int]) -> None:
        t0 = time.perf_counter()
        rgb, depth = base_env_of(self).render_cameras((self.camera,), depth=True)[self.camera]
        t1 = time.perf_counter()
        n = len(self._trackers)
        rgb, depth, state = rgb.reshape(n, *rgb.shape[-3:]), depth.reshape(n, *depth.shape[-3:]), state.reshape(n, -1)
        for i in envs:
            dets, held = perceive_rgbd(rgb[i], depth[i], state[i], self.calibration)
            self._trackers[i].update(dets, held, state[i])
            self._since[i] = 0
            self._wait[i] = self.retry if self._trackers[i].needs_look else self.every
        self.frames += 1
        self.render_s += t1 - t0
        self.perceive_s += time.perf_counter() - t1

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        rows = torch.stack([t.tensor() for t in self._trackers]).to(td.device)
        return td.set(self.out_key, rows.reshape(*td.batch_size, len(self.specs), O.OBJECT_FEATURES))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n = int(tensordict_reset.batch_size.numel())
        if len(self._trackers) != n:
            self._trackers = [ObjectTracker(self.specs) for _ in range(n)]
            self._since, self._wait = [0] * n, [self.every] * n
        mask = None if tensordict is None else tensordict.get("_reset", None)
        envs = list(range(n)) if mask is None else mask.reshape(-1).nonzero().reshape(-1).tolist() or list(range(n))
        for i in envs:
            self._trackers[i].reset()
        self._look(tensordict_reset.get(STATE_KEY), envs)
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        state = next_tensordict.get(STATE_KEY).reshape(len(self._trackers), -1)
        due = []
        for i, t in enumerate(self._trackers):
            self._since[i] += 1
            if self._since[i] >= self._wait[i]:
                due.append(i)
            else:
                t.track(state[i])
        if due:
            self._look(state, due)
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        observation_spec[self.out_key] = Unbounded((*shape, len(self.specs), O.OBJECT_FEATURES), device=observation_spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(objects={len(self.specs)}, every={self.every}, camera={self.camera!r})"
