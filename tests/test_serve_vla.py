"""OpenPIVLA against a live `sarl serve-vla` process on 127.0.0.1 (a real websocket server).

The metadata handshake and ``/healthz``; the served FlowVLA answers exactly as the in-process one
(with and without the noise extension); the observation keys and image sizes arrive as sent; a
server-side error surfaces as a clear client error and the next query goes through; the client
reconnects after the server restarts; a DSRL run over the socket equals the in-process run.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
from servers import ROOT, free_port, sarl_server

from sarl_torchrl.vla.openpi import OpenPIError, OpenPIVLA

PUSH_VLA = ["vla=custom", "vla._target_=examples.pixel_push_vla.PixelPushVLA"]
JOINT_VLA = ["vla=custom", "vla._target_=helper_vlas.JointEchoVLA"]


@contextmanager
def serve(tmp: Path, *overrides: str, port: int | None = None):
    """A `sarl serve-vla` process (cwd = the repo root, so examples/ imports); yields (port, summary path)."""
    port = port or free_port()
    out = tmp / f"server-{port}-{time.monotonic_ns()}"
    with sarl_server("serve-vla", port, out, b"OK\n", *overrides):
        yield port, out / "summary.json"


@pytest.fixture(scope="module")
def flow_server(tmp_path_factory):
    with serve(tmp_path_factory.mktemp("serve-vla")) as (port, summary):
        yield port, summary


def _obs(n_objects: int = 5, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 8, generator=g), torch.randn(1, n_objects, 12, generator=g)


def test_handshake_metadata_and_healthz(flow_server):
    from sarl_torchrl.vla.flow import checkpoint_digest

    port, _ = flow_server
    client = OpenPIVLA(port=port)
    md = client.metadata
    assert md["vla"] == "FlowVLA" and md["chunk_size"] == 10 and md["action_dim"] == 7 and md["noise_shape"] == [10, 7]
    assert md["needs_objects"] is True and md["stateful"] is False and "noise" in md["extensions"]
    assert client.checkpoint_digest == checkpoint_digest()  # run summaries name the served weights
    assert client.chunk_size == 10 and client.noise_shape == (10, 7) and client.needs_objects
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=5) as r:
        assert r.status == 200 and r.read() == b"OK\n"
    client.close()


def test_served_flow_equals_in_process_with_and_without_noise(flow_server):
    from sarl_torchrl.vla.flow import FlowVLA

    port, _ = flow_server
    client, local = OpenPIVLA(port=port), FlowVLA.load(noise_temperature=0.0)
    state, objects = _obs()
    prompts = ["pick up the red cube"]
    assert torch.equal(client.act(state, objects, prompts), local.act(state, objects, prompts))
    noise = torch.randn(1, 10, 7, generator=torch.Generator().manual_seed(1))
    steered = client.act(state, objects, prompts, noise=noise)
    assert torch.equal(steered, local.act(state, objects, prompts, noise=noise))
    assert not torch.equal(steered, client.act(state, objects, prompts))  # the noise was used
    lat = client.latency_summary()
    assert lat["queries"] == 3 and lat["mean_ms"] > 0 and lat["server_infer_mean_ms"] > 0


def test_server_error_is_a_clear_client_error_and_the_next_query_works(flow_server):
    port, _ = flow_server
    client = OpenPIVLA(port=port, backoff_s=0.05)
    state, objects = _obs()
    with pytest.raises(OpenPIError, match=r"failed: ValueError: observation/objects must have shape \(None, 12\).*\(5, 11\)"):
        client.act(state, objects[..., :11], ["pick up the red cube"])
    with pytest.raises(OpenPIError, match="prompt"):
        client.act(state, objects, [" "])
    assert client.act(state, objects, ["pick up the red cube"]).shape == (1, 10, 7)
    assert client.reconnects == 2


def test_unreachable_server_is_a_clear_error():
    with pytest.raises(OpenPIError, match="no openpi policy server at ws://127.0.0.1:.* after 2 attempts"):
        OpenPIVLA(port=free_port(), max_reconnects=1, backoff_s=0.05)


def test_client_reconnects_after_the_server_restarts(tmp_path):
    port = free_port()
    state, objects = _obs()
    with serve(tmp_path, port=port):
        client = OpenPIVLA(port=port, backoff_s=0.2, max_reconnects=8)
        first = client.act(state, objects, ["pick up the red cube"])
    with serve(tmp_path, port=port) as (_, summary):
        again = client.act(state, objects, ["pick up the red cube"])
    assert torch.equal(first, again) and client.reconnects == 1
    assert json.loads(summary.read_text())["requests"] == 1 and json.loads(summary.read_text())["connections"] == 1


def test_pixel_vla_observation_keys_and_image_sizes_as_sent(tmp_path):
    """A served VLA that reads a camera: the client renders it at every query and sends it
    under observation/<camera> at the configured size (resized with padding), HWC uint8."""
    import warnings

    from examples.pixel_push_vla import PixelPushVLA
    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.transforms.vla import vla_inputs
    from sarl_torchrl.vla.adapters import resize_with_pad

    with serve(tmp_path, *PUSH_VLA) as (port, summary):
        client = OpenPIVLA(port=port, observation={"image_size": [96, 96]})
        assert client.cameras == ("base_camera",) and not client.needs_objects and client.chunk_size == 2
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = ManiSkillEnv("PushCube-v1", camera_sizes={"base_camera": 128}, instruction="push the cube")
        env.set_seed(0)
        td = env.reset()
        inputs = vla_inputs(client, env, 1)
        assert inputs["images"]["base_camera"].shape == (1, 3, 128, 128)
        served = client.act(td["observation", "state"][None], None, ["push the cube"], **inputs)
        env.close()
    local = PixelPushVLA().act(
        td["observation", "state"][None],
        None,
        ["push the cube"],
        images={"base_camera": resize_with_pad(inputs["images"]["base_camera"], 96, 96)},
    )
    assert torch.equal(served, local)
    s = json.loads(summary.read_text())
    assert s["observation_keys"] == ["observation/base_camera", "observation/state", "prompt"]
    assert s["image_shapes"] == {"base_camera": [3, 96, 96]} and s["requests"] == 1


def _train(args: list[str]) -> tuple[str, dict]:
    out = Path(next(a for a in args if a.startswith("out="))[4:])
    r = subprocess.run(
        [sys.executable, "-m", "sarl_torchrl.cli", "train", *args], cwd=ROOT, capture_output=True, text=True, timeout=900
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return (out / "episodes.csv").read_text(), json.loads((out / "summary.json").read_text())


def test_dsrl_over_the_socket_equals_in_process(flow_server, tmp_path):
    """`sarl train method=dsrl vla=openpi` against the served FlowVLA = `vla=flow` in-process, row
    for row: DSRL steers the served VLA through the noise extension. (SARL's 100-episode run both
    ways, on SARL-Bench v1, is in docs/results/archive/openpi_vla/; this keeps the suite short.)"""
    port, _ = flow_server
    common = [
        "method=dsrl",
        "task=SARL-PlaceCubeOnPlate-v2",
        "train.num_episodes=2",
        "train.learning_starts=1",
        "eval.eval_every=2",
        "eval.num_evaluations=1",
        "logger.wandb=false",
        "video.enabled=false",
        "seed=0",
        "train.multi_grad_step=1",
        "train.offline_multi_grad_step=1",
        "sac.num_qs=2",
        "sac.batch_size=4",
        "threads=1",
    ]
    local = _train([*common, "vla=flow", f"out={tmp_path / 'local'}"])
    remote = _train([*common, "vla=openpi", f"vla.port={port}", f"out={tmp_path / 'socket'}"])
    assert local[0] == remote[0] and len(local[0].splitlines()) == 3  # header + 2 episodes
    assert local[1]["evals"] == remote[1]["evals"] and local[1]["vla_checkpoint"] == remote[1]["vla_checkpoint"]


def test_a_served_vla_that_reads_joints_gets_them_and_a_slow_answer_is_a_timeout(tmp_path, monkeypatch):
    import os

    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    with serve(tmp_path, *JOINT_VLA) as (port, summary):
        client = OpenPIVLA(port=port, timeout_s=0.5)
        assert client.reads_joints and not client.needs_objects
        qpos = torch.arange(9, dtype=torch.float32)[None] / 10
        state = torch.zeros(1, 8)
        chunk = client.act(state, None, ["move"], qpos=qpos)
        assert torch.allclose(chunk[0, :, :6], qpos[0, :6].expand(2, 6)) and torch.allclose(chunk[0, :, 6], torch.tensor(1.5))
        t0 = time.monotonic()
        with pytest.raises(OpenPIError, match="did not answer within 0.5 s"):
            client.act(state, None, ["sleep 2"], qpos=qpos)
        assert time.monotonic() - t0 < 1.5  # not resent on a new connection and waited for again
    assert "observation/qpos" in json.loads(summary.read_text())["observation_keys"]


def test_a_served_flow_vla_at_a_noise_temperature_equals_in_process_draw_for_draw(tmp_path):
    """The client draws the initial noise the served FlowVLA announces (its temperature), from its own
    seeded generator, as the in-process VLA does: the same seed gives the same chunks, query after query."""
    from sarl_torchrl.vla.flow import FlowVLA

    with serve(tmp_path, "vla.noise_temperature=0.5") as (port, _):
        client = OpenPIVLA(port=port, seed=3)
        local = FlowVLA.load(noise_temperature=0.5, seed=3)
        assert client.noise_temperature == 0.5 and client.get_rng_state() is not None
        state, objects = _obs()
        for _ in range(3):
            assert torch.equal(
                client.act(state, objects, ["pick up the red cube"]), local.act(state, objects, ["pick up the red cube"])
            )


def test_batch_true_answers_concurrent_runs_together_close_to_one_at_a_time(tmp_path):
    """`serve-vla batch=true`: requests that wait while one is served share one `act` call; each answer
    is its own (float rounding apart from the one-at-a-time answer), a bad request gets its own error."""
    from concurrent.futures import ThreadPoolExecutor

    from sarl_torchrl.vla.flow import FlowVLA
    from sarl_torchrl.vla.server import PolicyEndpoint

    local = FlowVLA.load(noise_temperature=0.0)
    asks = [(*_obs(seed=i), torch.randn(1, 10, 7, generator=torch.Generator().manual_seed(100 + i))) for i in range(8)]
    prompts = ["pick up the red cube", "place it on the green plate"]
    with serve(tmp_path, "batch=true", "max_batch=4") as (port, summary):

        def client(k):
            c = OpenPIVLA(port=port)
            try:
                return [c.act(s, o, [prompts[(i + k) % 2]], noise=n) for i, (s, o, n) in enumerate(asks)]
            finally:
                c.close()

        with ThreadPoolExecutor(4) as pool:
            answers = list(pool.map(client, range(4)))
    for k, got in enumerate(answers):
        for i, (s, o, n) in enumerate(asks):
            torch.testing.assert_close(got[i], local.act(s, o, [prompts[(i + k) % 2]], noise=n), atol=1e-5, rtol=0)
    st = json.loads(summary.read_text())
    assert st["requests"] == 32 and st["batched_requests"] == 32 and st["batches"] < 32  # some were answered together
    endpoint = PolicyEndpoint(local)
    s, o, n = asks[0]
    good = {
        "observation/state": s[0].numpy(),
        "observation/objects": o[0].numpy(),
        "prompt": "pick up the red cube",
        "noise": n[0].numpy(),
    }
    replies = endpoint.infer_batch([good, {**good, "prompt": ""}, good])
    assert isinstance(replies[1], ValueError) and "prompt" in str(replies[1])
    assert replies[0]["server_timing"]["batch"] == 2
    torch.testing.assert_close(torch.as_tensor(replies[0]["actions"]), torch.as_tensor(replies[2]["actions"]), atol=1e-5, rtol=0)
