"""Check a finished DSRL / Residual RL run's critics against the returns they were trained on.

    python scripts/critic_check.py RUN_DIR [RUN_DIR ...]

Writes RUN_DIR/critic_check.json per run and prints one line each (see
sarl_torchrl/recipes/critic_check.py for what is measured and why).
"""

from __future__ import annotations

import sys

import torch

from sarl_torchrl.recipes.critic_check import check_run


def _signed(x: float | None) -> str:
    return "n/a (no return varies)" if x is None else f"{x:+.2f}"


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    for d in argv:
        r = check_run(d)
        print(
            f"{r['task']} {r['method']} seed {r['seed']}: success {r['final_success_rate']:.2f}, "
            f"Q {r['q_min_mean']:.2f} vs return-to-go {r['return_to_go_mean']:.2f} "
            f"(entropy bonus ~{r['entropy_bonus_in_q_estimate']:.1f}), "
            f"corr(Q, return) {_signed(r['corr_q_vs_return_to_go'])}, first decisions "
            f"{_signed(r['corr_q_vs_return_to_go_first_decisions'])}"
            + (
                f", prefers the actor's mode to the neutral action in "
                f"{100 * r['fraction_of_states_preferring_actor_mode']:.0f}% of states (nearest stored action "
                f"{r['stored_action_distance_to_neutral_min']:.2f} from it, the mode "
                f"{r['actor_mode_distance_to_neutral_mean']:.2f})"
                if "fraction_of_states_preferring_actor_mode" in r
                else ""
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
