"""The decision replay buffer: what a transition holds, sampling, persistence."""

import pytest
import torch
from tensordict import TensorDict

from sarl_torchrl.data import make_replay_buffer, transition
from sarl_torchrl.data.replay import buffer_state, load_buffer_state


def step_td(i: int) -> TensorDict:
    return TensorDict(
        {
            "observation": {"state": torch.full((8,), float(i)), "objects": torch.zeros(2, 12)},
            "action": torch.tensor(i % 4),
            "action_mask": torch.tensor([True, True, False, True]),
            "prompt": "ignored",
            "step_count": torch.tensor([i]),
            "next": {
                "observation": {"state": torch.full((8,), i + 1.0), "objects": torch.zeros(2, 12)},
                "step_count": torch.tensor([i + 1]),
                "reward": torch.tensor([float(i)]),
                "done": torch.tensor([False]),
                "terminated": torch.tensor([False]),
                "truncated": torch.tensor([False]),
                "action_mask": torch.tensor([False, True, True, False]),
                "episode_reward": torch.tensor([1.0]),
                "prompt": f"prompt {i}",
            },
        },
        [],
    )


def test_transition_keeps_the_next_candidate_mask_and_drops_logs():
    t = transition(step_td(3), "policy")
    assert t["next", "action_mask"].tolist() == [False, True, True, False]
    assert t["collected_by"].item() == 1 and "prompt" not in t.keys() and ("next", "episode_reward") not in t.keys(True)
    assert t["next", "prompt"] == "prompt 3"  # the text the VLA was sent
    assert t["step_count"].item() == 3 and t["next", "step_count"].item() == 4  # a time-aware Q-function reads both
    with pytest.raises(KeyError, match="SemanticActionSpace"):
        transition(step_td(0).exclude(("next", "action_mask")), "policy")
    with pytest.raises(ValueError):
        transition(step_td(0), "teleop")


@pytest.mark.parametrize("storage", ["memory", "memmap"])
def test_sample_and_dumps_loads_roundtrip(tmp_path, storage):
    rb = make_replay_buffer(100, batch_size=16, storage=storage, scratch_dir=tmp_path / "mm")
    text = storage == "memory"  # memmap storage keeps one string per key, so the runs leave the text out there
    for i in range(10):
        rb.extend(transition(step_td(i), "random", text=text).unsqueeze(0))
    b = rb.sample()
    assert b.batch_size == (16,) and b["next", "action_mask"].shape == (16, 4)
    assert torch.equal(b["next", "observation", "state"], b["observation", "state"] + 1)
    # A checkpoint's round trip (torch.save, weights_only load) keeps tensors and prompt texts.
    torch.save(buffer_state(rb), tmp_path / "state.pt")
    rb2 = make_replay_buffer(100, batch_size=16, storage=storage, scratch_dir=tmp_path / "mm2")
    load_buffer_state(rb2, torch.load(tmp_path / "state.pt", weights_only=True))
    assert len(rb2) == 10
    assert torch.equal(rb2[:]["next", "reward"], rb[:]["next", "reward"])
    if not text:
        assert ("next", "prompt") not in rb2[:].keys(True)
        return
    assert rb2[:].get(("next", "prompt")).tolist() == [f"prompt {i}" for i in range(10)]
    # Sampled batches (what a loss gets) leave the text out; the rows they come from keep it.
    b, info = rb2.sample(return_info=True)
    assert ("next", "prompt") not in b.keys(True)
    stored = rb2[:]
    assert (b == stored.exclude(("next", "prompt"))[info["index"]]).all()
    assert [stored.get(("next", "prompt")).tolist()[i] for i in info["index"].tolist()] == [
        f"prompt {int(r)}" for r in b["next", "reward"].flatten()
    ]


def test_bad_buffer_arguments():
    with pytest.raises(ValueError):
        make_replay_buffer(0, 1)
    with pytest.raises(ValueError, match="storage"):
        make_replay_buffer(10, 1, storage="cloud")
