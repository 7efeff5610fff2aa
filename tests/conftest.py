import os
import warnings

import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*render device.*")


@pytest.fixture(scope="session")
def task_ids():
    from sarl_torchrl.envs.tasks import TASKS

    return list(TASKS)
