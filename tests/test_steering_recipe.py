"""`sarl train method=dsrl|residual`: stock SACLoss baselines, a few episodes end to end."""

import json

import pytest
import torch
from torchrl.objectives import SACLoss

from sarl_torchrl.cli import load_config, main
from sarl_torchrl.objectives import EnsembleSACLoss
from sarl_torchrl.recipes.steering import make_steering_run

TINY = [
    "task=SARL-PlaceCubeOnPlate-v2",
    "train.num_episodes=3",
    "train.learning_starts=1",
    "train.multi_grad_step=2",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=8",
    "eval.eval_every=3",
    "eval.num_evaluations=1",
    "logger.wandb=false",
    "threads=1",
    "video.enabled=false",
]


@pytest.mark.parametrize("method,dim", [("dsrl", 7), ("residual", 70)])
def test_recipe_runs_a_few_episodes_with_torchrls_sac(tmp_path, method, dim):
    out = tmp_path / method
    assert main(["train", f"method={method}", *TINY, f"out={out}"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["method"] == method and s["action_dim"] == dim and s["target_entropy"] == -dim / 2
    assert s["high_level_step"] == 10 and s["episodes"] == 3
    assert s["transitions"] > 0 and s["grad_steps"] > 0 and s["env_steps"] >= s["transitions"] * 1
    assert [e["episode"] for e in s["evals"]] == [3] and s["evals"][0]["env_steps"] == s["env_steps"]
    assert (out / "curve.png").exists() and (out / "episodes.csv").exists()
    if method == "dsrl":  # sarl eval run=DIR makes the run's last evaluation again from its checkpoint (one code path for both)
        assert main(["eval", f"run={out}", f"out={tmp_path / 'again'}"]) == 0
        assert _csv(tmp_path / "again" / "evals.csv") == _csv(out / "evals.csv")
    cfg = load_config("train", [f"method={method}", *TINY, f"out={tmp_path / 'x'}"])
    run = make_steering_run(cfg)
    loss = run.learner.loss  # the stock loss's subclass, at DSRL's authors' settings (objectives/ensemble_sac.py)
    assert type(loss) is EnsembleSACLoss and isinstance(loss, SACLoss) and not loss.stock
    assert (loss.critic_reduction, loss.backup_entropy, loss.num_qvalue_nets) == ("mean", False, 2)
    run.env.close()


@pytest.mark.parametrize("method", ["dsrl", "residual"])
def test_the_recipes_learner_finds_a_bandits_best_action(tmp_path, method):
    """The run's own SACLoss, optimizers and ``learn`` step, on one real observation and one-step episodes
    whose reward peaks at a = 0.5: the policy's mode must head there (the wiring learns, not just runs).
    A low ``sac.init_temperature``: these rewards are small, and at 1.0 the entropy bonus outweighs them."""
    cfg = load_config("train", [f"method={method}", *TINY, "sac.batch_size=64", "sac.init_temperature=0.01", f"out={tmp_path}"])
    run = make_steering_run(cfg)
    try:
        torch.manual_seed(0)
        obs_keys = [k for k in run.keys if k != "action" and not (isinstance(k, tuple) and k[0] == "next")]
        obs = run.env.reset().select(*obs_keys)
        n, target = 512, torch.full((run.env.action_spec.shape[-1],), 0.5)
        data = obs.unsqueeze(0).expand(n).clone()
        data["action"] = torch.rand(n, run.env.action_spec.shape[-1]) * 2 - 1
        data["next"] = obs.unsqueeze(0).expand(n).clone()
        data["next", "reward"] = -((data["action"] - target) ** 2).mean(-1, keepdim=True)
        data["next", "done"] = data["next", "terminated"] = torch.ones(n, 1, dtype=torch.bool)
        data["next", "truncated"] = torch.zeros(n, 1, dtype=torch.bool)

        def miss():
            with torch.no_grad():
                return float((run.actor.get_dist(obs.clone()).deterministic_sample - target).norm())

        before = miss()
        for _ in range(300):
            run.learner.learn(data[torch.randint(0, n, (64,))])
        assert miss() < 0.5 * before
    finally:
        run.env.close()


def test_full_noise_dsrl_and_a_resume_of_the_finished_run(tmp_path):
    out = tmp_path / "full"
    args = ["train", "method=dsrl", "outer_policy.noise_mode=full", *TINY, "train.checkpoint_every=1"]
    assert main([*args, "train.num_episodes=2", f"out={out}"]) == 0
    first = json.loads((out / "summary.json").read_text())
    assert first["action_dim"] == 70
    assert main([*args, "train.num_episodes=3", "resume=true", f"out={out}"]) == 2  # another length: another run
    assert main([*args, "train.num_episodes=2", "resume=true", f"out={out}"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed"] and s["episodes"] == 2 and s["transitions"] == first["transitions"] and s["evals"] == first["evals"]


def test_bad_settings_are_errors(tmp_path, capsys):
    assert main(["train", "method=dsrl", *TINY, "train.human_demos=1", f"out={tmp_path}"]) == 2
    assert "train.human_demos" in capsys.readouterr().err
    assert main(["train", "method=dsrl", "vla=skill", *TINY, f"out={tmp_path}"]) == 2
    assert "noise" in capsys.readouterr().err
    with pytest.raises(ValueError, match="action_dim"):
        main(["train", "method=residual", *TINY, "outer_policy.action_dim=7", f"out={tmp_path}"])
    assert main(["train", "method=residual", *TINY, "sac.critic_reduction=max", f"out={tmp_path}"]) == 2
    assert "sac.critic_reduction" in capsys.readouterr().err


def _csv(path):
    import csv

    with open(path) as f:
        return list(csv.DictReader(f))
