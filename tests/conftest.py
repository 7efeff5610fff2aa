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
