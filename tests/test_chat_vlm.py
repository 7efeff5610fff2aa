"""ChatVLM against a live `sarl serve-vlm` process on 127.0.0.1 (a real HTTP server, never a patched client).

Round trips of propose / select / next_prompt; the image arrives as a data URL of the configured
size and ``response_format`` is sent; the served ImageVLM answers exactly as the in-process one
(seeds per call); every injected fault kind is survived and counted; the API key is in no file a
run writes; a replayed transcript reproduces the recorded run.
"""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
from servers import free_port, sarl_server

from sarl_torchrl.vlm.base import FAULT_KINDS, Scene, Turn, VLMFault

SECRET = "sk-test-0123456789-DO-NOT-LEAK"
INSTR = "put the red cube on the plate on the right, then put the blue cube in the bin"
TASK = "SARL-RightPlateAndBin-v3"


@contextmanager
def serve(tmp: Path, *overrides: str):
    """A `sarl serve-vlm` process; yields (base_url, path of the summary it writes on shutdown)."""
    port = free_port()
    out = tmp / f"server-{port}"
    with sarl_server("serve-vlm", port, out, b"ok", *overrides):
        yield f"http://127.0.0.1:{port}/v1", out / "summary.json"


@pytest.fixture(scope="module")
def frames():
    """Two real 256x256 renders of the task (a reset and the scene a few steps later)."""
    import torch

    from sarl_torchrl.envs.maniskill import ManiSkillEnv

    env = ManiSkillEnv(TASK, image="on_demand", image_size=256)
    try:
        env.set_seed(3)
        td = env.reset()
        a = env.render_image()
        for _ in range(10):
            td["action"] = torch.tensor([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
            td = env.step(td)["next"]
        return a, env.render_image()
    finally:
        env.close()


def _chat(url, **kw):
    from sarl_torchrl.vlm.chat import ChatVLM

    os.environ["SARL_TEST_KEY"] = SECRET
    return ChatVLM(model="sarl-vlm", base_url=url, api_key_env="SARL_TEST_KEY", **kw)


def test_round_trips_equal_the_in_process_vlm(tmp_path, frames):
    from sarl_torchrl.vlm.image import ImageVLM

    a, b = frames
    with serve(tmp_path) as (url, summary_path):
        chat = _chat(url, seed=5, record_to=tmp_path / "t.jsonl", image_resolution=[128, 128])
        local = ImageVLM(seed=5)
        cache = ["pick up the red cube", "place it on the right plate", "put it in the bin", "reset to home"]
        for vlm in (chat, local):
            vlm.out = [
                vlm.propose(a, INSTR, 4),
                vlm.select(a, INSTR, cache, 2),
                vlm.next_prompt(b, INSTR, [Turn("pick up the red cube", a)]),
                vlm.propose_batch([a, b], INSTR, 3),
            ]
        assert chat.num_calls == local.num_calls == 5
    # 128 px on the wire vs 256 px in-process: what is seen may differ only through the resolution;
    # the same image size gives the same answers (next test) -- here: shapes of the answers.
    p, s, nxt, batch = chat.out
    assert 1 <= len(p) <= 4 and set(s) <= set(cache) and len(s) >= 1 and isinstance(nxt, str) and len(batch) == 2
    summary = json.loads(summary_path.read_text())
    assert summary["requests"] == 5 and summary["image_sizes"] == [[128, 128]]
    assert summary["with_response_format"] == 5 and summary["seeds"] == 5
    lines = [json.loads(x) for x in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert sorted(e["k"] for e in lines) == [1, 2, 3, 4, 5] and all(len(e["images_sha256"][0]) == 64 for e in lines)
    assert SECRET not in (tmp_path / "t.jsonl").read_text()


def test_served_answers_equal_the_in_process_ones_at_the_same_size(tmp_path, frames):
    from sarl_torchrl.vlm.image import ImageVLM

    a, b = frames
    with serve(tmp_path) as (url, _):
        chat, local = _chat(url, seed=11), ImageVLM(seed=11)
        cache = ["pick up the red cube", "place it on the right plate", "put it in the bin", "reset to home", "lift up"]
        for _ in range(3):
            assert chat.propose(a, INSTR, 4) == local.propose(a, INSTR, 4)
            assert chat.select(b, INSTR, cache, 3) == local.select(b, INSTR, cache, 3)
        # The gripper reading travels as a line of the request text and the server reads it back:
        # over HTTP as in-process, for an open hand and for one closed on something.
        for width in (0.08, 0.0351):
            state = torch.zeros(8)
            state[7] = width
            scene = Scene(torch.zeros(0, 12), state)
            assert chat.propose(a, INSTR, 4, scene=scene) == local.propose(a, INSTR, 4, scene=scene)
            assert chat.select(b, INSTR, cache, 3, scene=scene) == local.select(b, INSTR, cache, 3, scene=scene)
            assert chat.next_prompt(b, INSTR, [Turn("pick up the red cube", a)], scene=scene) == local.next_prompt(
                b, INSTR, [Turn("pick up the red cube", a)], scene=scene
            )


def test_every_injected_fault_kind_is_survived_and_counted(tmp_path, frames):
    a, _ = frames
    kinds = ["timeout", "500", "429", "malformed", "empty", "huge", "not_in_cache", "injection"]
    with serve(tmp_path, "faults.rate=0.6", f"faults.kinds=[{','.join(kinds)}]", "faults.timeout_s=1.5", "faults.seed=1") as (
        url,
        summary_path,
    ):
        chat = _chat(url, seed=2, timeout_s=1.0, max_retries=1, record_to=tmp_path / "t.jsonl")
        cache = ["pick up the red cube", "place it on the right plate", "put it in the bin"]
        ok, faults = 0, {}
        for i in range(40):
            try:
                if i % 2:
                    chat.select(a, INSTR, cache, 2)
                else:
                    chat.propose(a, INSTR, 3)
                ok += 1
            except VLMFault as f:  # nothing else may come out
                faults[f.kind] = faults.get(f.kind, 0) + 1
    injected = json.loads(summary_path.read_text())["faults_injected"]
    assert set(injected) == set(kinds), injected  # 40 requests at 0.6 meet every kind
    assert ok > 0 and set(faults) <= set(FAULT_KINDS)
    # What the client saw, by kind: reply faults directly, transport faults through retries.
    assert {"malformed", "empty", "oversized", "not_in_cache", "invalid_prompt"} <= set(faults), faults
    assert (
        chat.retries
        and any(r.startswith("timeout") for r in chat.retries)
        and any(":500" in r or ":429" in r for r in chat.retries)
    )
    lines = [json.loads(x) for x in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert sum(1 for e in lines if e["fault"]) == sum(faults.values()) and len(lines) == 40


TINY = [
    "task=SARL-PlaceCubeOnPlate-v2",  # two decisions an episode: the protocol, not the task, is tested
    "train.num_episodes=2",
    "train.learning_starts=1",
    "train.multi_grad_step=1",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=4",
    "eval.eval_every=2",
    "eval.num_evaluations=1",
    "logger.wandb=false",
    "video.enabled=false",
    "vla=skill",
    "threads=1",
]


def _train(args, capfd):
    """`sarl train` in this process (the server is the other process); nothing it prints shows the key."""
    from sarl_torchrl.cli import main

    assert main(["train", *args]) == 0
    out = capfd.readouterr()
    assert SECRET not in out.out + out.err


def test_a_run_over_http_equals_the_in_process_vlm_leaks_no_key_and_replays(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("SARL_TEST_KEY", SECRET)
    with serve(tmp_path) as (url, _):
        _train([*TINY, "vlm=chat", f"vlm.base_url={url}", "vlm.api_key_env=SARL_TEST_KEY", f"out={tmp_path / 'http'}"], capfd)
    _train([*TINY, "vlm=image", f"out={tmp_path / 'local'}"], capfd)
    transcript = tmp_path / "http" / "vlm_transcript.jsonl"
    _train([*TINY, "vlm=replay", f"vlm.transcript={transcript}", f"out={tmp_path / 'replay'}"], capfd)

    def rows(name):
        return (tmp_path / name / "episodes.csv").read_text(), json.loads((tmp_path / name / "summary.json").read_text())

    http, local, replay = rows("http"), rows("local"), rows("replay")
    assert http[0] == local[0] == replay[0]  # the protocol changes nothing; the transcript reproduces it
    assert http[1]["evals"] == local[1]["evals"] == replay[1]["evals"]
    assert http[1]["prompt_cache"] == local[1]["prompt_cache"] == replay[1]["prompt_cache"]
    assert transcript.exists() and len(transcript.read_text().splitlines()) == http[1]["vlm_calls"]["total"]
    for path in (tmp_path / "http").rglob("*"):  # the key is in no file the run wrote
        if path.is_file():
            assert SECRET.encode() not in path.read_bytes(), path
