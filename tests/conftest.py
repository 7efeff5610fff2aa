import os
import warnings

import pytest
import torch

import sarl_torchrl  # noqa: F401  before any torch operation: it pins the kernel width, as in every `sarl` process

os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*render device.*")

# mani_skill builds its log handler with `logging.StreamHandler()` on first import, which binds
# whatever sys.stderr is then. Imported first inside a test that uses capsys, the handler keeps
# that test's capture stream; once it is closed, every later mani_skill log line prints
# "--- Logging error ---" into whichever test is running. Importing it here binds pytest's
# session-long capture instead.
import mani_skill.utils.logging_utils  # noqa: E402,F401


@pytest.fixture(scope="session")
def task_ids():
    from sarl_torchrl.envs.tasks import TASKS

    return list(TASKS)


# The longest modules (seconds in a full run, 2026-12-25), started first: with `-n 2 --dist
# loadscope` each module runs on one process, and a long one picked up last leaves the other
# process idle at the end (longest-first scheduling). Only the order changes; no test does.
LONGEST_FIRST = (
    "test_exits.py",  # 180
    "test_examples.py",  # 107
    "test_parallel_workers.py",  # 97
    "test_eval_isolation.py",  # 86
    "test_chaos_resume.py",  # 79
    "test_serve_vla.py",  # 69
    "test_oracle.py",  # 66
    "test_chat_vlm.py",  # 63
    "test_sarl_recipe.py",  # 61
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
