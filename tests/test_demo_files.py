"""data/demo_files.py: demonstrations saved and loaded without pickle, re-read under another prompt cache."""

import json

import pytest
import torch
from tensordict import TensorDict

from sarl_torchrl.data import PromptCache
from sarl_torchrl.data.demo_files import load_demos, remap_to_cache, save_demos

K = 4
FILE_CACHE = ["pick up the red cube", "place it on the plate", "", "open the gripper"]


def _transitions(n=5):
    torch.manual_seed(0)
    slots = torch.tensor([0, 1, 3, 0, 1])[:n]
    out = []
    for i in range(n):
        mask = torch.tensor([True, True, False, True])
        out.append(
            TensorDict(
                {
                    "observation": {"state": torch.randn(8), "perceived_objects": torch.randn(3, 12)},
                    "action": slots[i],
                    "action_mask": mask,
                    "collected_by": torch.tensor(2),
                    "step_count": torch.tensor([i]),
                    "next": {
                        "observation": {"state": torch.randn(8), "perceived_objects": torch.randn(3, 12)},
                        "reward": torch.randn(1),
                        "done": torch.tensor([i == n - 1]),
                        "terminated": torch.tensor([False]),
                        "truncated": torch.tensor([i == n - 1]),
                        "action_mask": torch.tensor([True, i % 2 == 0, False, True]),
                        "step_count": torch.tensor([i + 1]),
                        "prompt": FILE_CACHE[int(slots[i])],
                    },
                },
                [],
            )
        )
    return out


def test_a_saved_demo_loads_back_equal_with_its_texts(tmp_path):
    trans = _transitions()
    episodes = [
        {"prompts": ["pick up the red cube", "place it on the plate"], "success": True, "retries": 0},
        {"prompts": ["open the gripper"], "success": False, "retries": 1},
    ]
    save_demos(tmp_path / "d", trans, [0, 0, 1, 1, 1], FILE_CACHE, episodes, task="SARL-PlaceCubeOnPlate-v2", recorded_by="test")
    td, doc = load_demos(tmp_path / "d")
    want = torch.stack([t.exclude(("next", "prompt")) for t in trans])
    assert set(td.exclude(("next", "prompt")).keys(True, True)) == set(want.keys(True, True))
    for k in want.keys(True, True):
        assert torch.equal(td.get(k), want.get(k)), k
    assert td.get(("next", "prompt")).tolist() == [t["next", "prompt"] for t in trans]
    assert doc["episodes"] == episodes and doc["task"] == "SARL-PlaceCubeOnPlate-v2" and doc["cache_prompts"] == FILE_CACHE
    assert not any(p.suffix == ".pt" or p.suffix == ".pkl" for p in (tmp_path / "d").iterdir())


def test_remapping_keeps_every_prompt_text_under_another_cache(tmp_path):
    save_demos(tmp_path / "d", _transitions(), [0] * 5, FILE_CACHE, [{"success": True}])
    td, doc = load_demos(tmp_path / "d")
    cache = PromptCache(6)
    cache.add(["open the gripper", "lift the cube"])  # a training cache that already holds other prompts
    out = remap_to_cache(td, doc["cache_prompts"], cache)
    assert [cache[int(a)] for a in out["action"]] == [FILE_CACHE[int(a)] for a in td["action"]]
    for key in ("action_mask", ("next", "action_mask")):
        for i in range(5):
            got = {cache[j] for j in torch.nonzero(out.get(key)[i]).flatten().tolist()}
            assert got == {FILE_CACHE[j] for j in torch.nonzero(td.get(key)[i]).flatten().tolist()}, key
    assert out.get("action_mask").shape == (5, 6)
    fresh = PromptCache(K)
    same = remap_to_cache(td, doc["cache_prompts"], fresh)  # a fresh cache of the same size: the file's slots
    assert torch.equal(same["action"], td["action"]) and torch.equal(same["action_mask"], td["action_mask"])


def test_bad_files_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a demo directory"):
        load_demos(tmp_path)
    save_demos(tmp_path / "d", _transitions(), [0] * 5, FILE_CACHE, [{}])
    doc = json.loads((tmp_path / "d" / "demos.json").read_text())
    (tmp_path / "d" / "demos.json").write_text(json.dumps({**doc, "format": "other/9"}))
    with pytest.raises(ValueError, match="format"):
        load_demos(tmp_path / "d")
    with pytest.raises(ValueError, match="episodes"):
        save_demos(tmp_path / "e", _transitions(), [0, 0, 0, 0, 3], FILE_CACHE, [{}])
    td = torch.stack([t.exclude(("next", "prompt")) for t in _transitions()])
    with pytest.raises(ValueError, match="slot 3"):
        remap_to_cache(td, ["a", "b", "", ""], PromptCache(4))
    with pytest.raises(ValueError, match="full"):
        remap_to_cache(td, FILE_CACHE, PromptCache(["x", "y", "z", ""]))
