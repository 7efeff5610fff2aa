"""`env.observation=camera`: no simulator object row reaches a VLA query, a VLM request or the replay buffer.

An audit records the simulator's object rows (``object_features()``, which only the audit and the task's
reward/success/oracle code call) after every reset and base step, and checks every row handed to a VLA
(``VLA.act``, whatever calls it: the VLA transform, Residual RL's proposal), every scene handed to a VLM
(``propose`` / ``select`` / ``next_prompt``) and every transition written to a replay buffer: a row equal to
a simulator row (all 12 features within 1e-6; perception is millimetres off) is a leak. A planted transform
that writes the simulator's rows where perception writes its own makes each of the three checks fail; a
served VLA is audited on what the real `sarl serve-vla` process says it was sent.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from servers import free_port, sarl_server
from torchrl.data import TensorDictReplayBuffer

from sarl_torchrl.cli import main
from sarl_torchrl.configs.checks import ConfigError, validate
from sarl_torchrl.envs.maniskill import OBJECTS_KEY, ManiSkillEnv
from sarl_torchrl.factories import make_vlm
from sarl_torchrl.transforms.perception import PerceptionTransform
from sarl_torchrl.transforms.vla import base_env_of
from sarl_torchrl.vlm.base import VLM

COMMON = [
    "task=SARL-PlaceCubeOnPlate-v2",
    "env.observation=camera",
    "eval.num_evaluations=1",
    "threads=1",
    "video.enabled=false",
]
TRAIN = [
    *COMMON,
    "logger.wandb=false",
    "outer_policy.obs=perceived",
    "train.num_episodes=1",
    "train.learning_starts=1",
    "train.multi_grad_step=1",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=4",
    "eval.eval_every=1",
]


class Audit:
    """The simulator's rows so far, and every leak found, by where it reached."""

    def __init__(self):
        self.truth: list[torch.Tensor] = []
        self._distinct = torch.zeros(0, 12)
        self.leaks = {"vla": 0, "vlm": 0, "replay": 0}
        self.checked = {"vla": 0, "vlm": 0, "replay": 0}

    def record(self, env: ManiSkillEnv) -> None:
        rows = env.unwrapped.object_features().reshape(-1, 12).detach().cpu().clone()
        self.truth.append(rows)
        self._distinct = torch.cat([self._distinct, rows]).unique(dim=0)  # what checks compare against

    def leaked(self, rows: torch.Tensor) -> bool:
        if not self.truth or rows is None:
            return False
        rows = rows.detach().reshape(-1, 12).float().cpu()
        return bool(((rows[:, None] - self._distinct[None]).abs().amax(-1) < 1e-6).any())

    def check(self, where: str, rows) -> None:
        if rows is None:
            return
        self.checked[where] += 1
        self.leaks[where] += self.leaked(torch.as_tensor(rows))


@pytest.fixture
def audit(monkeypatch):
    a = Audit()
    for name in ("_reset", "_step"):
        original = getattr(ManiSkillEnv, name)

        def recorded(self, *args, _original=original, **kw):
            out = _original(self, *args, **kw)
            if self.has_objects:
                a.record(self)
            return out

        monkeypatch.setattr(ManiSkillEnv, name, recorded)

    def vla_act(original):
        def act(self, state, objects, prompts, *args, **kw):
            a.check("vla", objects)
            return original(self, state, objects, prompts, *args, **kw)

        return act

    import sarl_torchrl.vla.flow as flow

    monkeypatch.setattr(flow.FlowVLA, "act", vla_act(flow.FlowVLA.act))
    for name in ("propose", "select", "next_prompt"):
        original = getattr(VLM, name)

        def asked(self, *args, _original=original, **kw):
            scene = kw.get("scene")
            a.check("vlm", None if scene is None else scene.objects)
            return _original(self, *args, **kw)

        monkeypatch.setattr(VLM, name, asked)
    original_extend = TensorDictReplayBuffer.extend

    def extend(self, data, *args, **kw):
        for key in data.keys(True, True):
            v = data.get(key)
            if isinstance(v, torch.Tensor) and v.is_floating_point() and v.shape[-1] == 12:
                a.check("replay", v)
        return original_extend(self, data, *args, **kw)

    monkeypatch.setattr(TensorDictReplayBuffer, "extend", extend)
    return a


def _leak_sim_rows(monkeypatch):
    """The planted reader: "perception" that copies the simulator's rows into the perceived key."""

    def write(self, td):
        rows = base_env_of(self).unwrapped.object_features()
        return td.set(self.out_key, rows.reshape(*td.batch_size, *rows.shape[-2:]).to(td.device))

    monkeypatch.setattr(PerceptionTransform, "_write", write)


@pytest.mark.parametrize(
    "args",
    [
        ["train", "method=sarl", "vlm=image", *TRAIN],
        ["train", "method=sarl", "vlm=image", *[o.replace("=perceived", "=pixels") for o in TRAIN]],
        ["train", "method=dsrl", *TRAIN],
        ["train", "method=residual", *TRAIN],
        ["train", "method=icl_vlm", "vlm=image", *TRAIN],
        ["eval", "method=prompt_oracle", *COMMON],
    ],
    ids=["sarl", "sarl_pixels", "dsrl", "residual", "icl_vlm", "prompt_oracle"],  # zero-shot: over serve-vla, below
)
def test_no_simulator_row_reaches_a_vla_a_vlm_or_the_replay_buffer(args, audit, tmp_path):
    assert main([*args, f"out={tmp_path}"]) == 0
    assert audit.truth, "the audit saw no simulator state"
    assert audit.checked["vla"] > 0  # the VLA was given (perceived) rows
    if "vlm=image" in args:
        assert audit.checked["vlm"] > 0
    if args[0] == "train" and "method=icl_vlm" not in args:
        assert audit.checked["replay"] > 0
    assert audit.leaks == {"vla": 0, "vlm": 0, "replay": 0}


def test_a_planted_simulator_reader_is_caught_at_the_vla_the_vlm_and_the_replay_buffer(audit, monkeypatch, tmp_path):
    _leak_sim_rows(monkeypatch)
    assert main(["train", "method=sarl", "vlm=image", *TRAIN, f"out={tmp_path}"]) == 0
    for where in ("vla", "vlm", "replay"):
        assert audit.leaks[where] > 0, f"a planted reader of the simulator's rows was not caught at the {where}"


def test_a_served_vla_is_sent_perceived_rows_only(audit, tmp_path):
    """Zero-shot over `sarl serve-vla record=true` (a real process), which lists what it was sent: no simulator row."""
    port = free_port()
    with sarl_server("serve-vla", port, tmp_path / "server", b"OK\n", "vla=flow", "record=true"):
        args = ["eval", "method=zero_shot", *COMMON, "vla=openpi", f"vla.port={port}", f"out={tmp_path / 'run'}"]
        assert main(args) == 0
    sent = np.load(tmp_path / "server" / "requests.npz")["objects"]
    assert sent.shape[0] > 10 and sent.shape[1:] == (4, 12)
    assert not audit.leaked(torch.from_numpy(sent))
    assert audit.leaked(torch.cat(audit.truth[:1]))  # the check itself can see a simulator row


def test_the_env_lets_no_object_row_out_and_refuses_privileged_parts():
    env = ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", observation="camera", image="on_demand", image_size=128)
    try:
        td = env.reset()
        assert OBJECTS_KEY not in td.keys(True) and OBJECTS_KEY not in env.observation_spec.keys(True)
        assert ("observation", "state") in td.keys(True) and "success" in td.keys()
        rgb, depth = env.render_cameras(("global",), depth=True)["global"]
        assert rgb.shape == (3, 128, 128) and depth.shape == (1, 128, 128) and depth.dtype == torch.int16
    finally:
        env.close()
    from sarl_torchrl.cli import load_config

    refused = {
        "outer_policy.obs=state": "outer_policy.obs=state is not allowed with env.observation=camera",
        "perception.vla=false": "perception.vla=false is not allowed with env.observation=camera",
    }
    for override, message in refused.items():
        cfg = load_config("train", ["env.observation=camera", "outer_policy.obs=perceived", "vlm=image", override])
        with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
            validate(cfg, "train")
    cfg = load_config("train", ["env.observation=camera", "outer_policy.obs=perceived", "vlm=scene"])
    with pytest.raises(ConfigError, match=r"vlm=scene is not allowed with env\.observation=camera"):
        make_vlm(cfg, 0)  # refused where it is built
