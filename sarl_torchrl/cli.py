"""The `sarl` command: `sarl <command> key=value ...` (Hydra overrides; outputs: docs/architecture.md, "Run outputs").

Each command has a config in ``sarl_torchrl/configs/<command>.yaml``; overrides use Hydra's
syntax and its checks (an unknown key is an error, ``+key=value`` adds one); then every value
is checked (:mod:`sarl_torchrl.configs.checks`). A bad value or a run directory that cannot be
used as asked (:class:`~sarl_torchrl.utils.run_dir.RunDirError`) exits 2 with the reason, never
a traceback. Every command writes ``<out>/summary.json``. ``python -m sarl_torchrl.cli`` is the same entry point.
"""

from __future__ import annotations

import json
import sys

from .configs import load_config

COMMANDS = {
    "oracle": "sarl_torchrl.recipes.oracle",
    "eval": "sarl_torchrl.recipes.eval",
    "pretrain-vla": "sarl_torchrl.vla.pretrain",
    "train": "sarl_torchrl.recipes.methods",
    "compare": "sarl_torchrl.grid.compare",
    "serve-vlm": "sarl_torchrl.vlm.server",
    "serve-vla": "sarl_torchrl.vla.server",
    "console": "sarl_torchrl.console.app",
}
USAGE = f"usage: sarl <command> [key=value ...]\ncommands: {', '.join(COMMANDS)}"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    command, overrides = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"sarl: unknown command {command!r}\n{USAGE}", file=sys.stderr)
        return 2
    bad = [o for o in overrides if "=" not in o]
    if bad:
        print(f"sarl: arguments must be key=value, got {bad}", file=sys.stderr)
        return 2
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        cfg = load_config(command, overrides)
    except (HydraException, OmegaConfBaseException) as err:
        print(f"sarl {command}: bad override: {err}", file=sys.stderr)
        return 2
    import importlib

    from .configs.checks import ConfigError, validate
    from .factories import import_user_modules
    from .utils.lifecycle import RunInterrupted, owned
    from .utils.run_dir import RunDirError

    try:
        # owned(): whatever the command opened (VLA/VLM clients, env workers) is closed here, on
        # every way out (utils/lifecycle.py).
        with owned():
            import_user_modules(cfg)  # env.imports: the user's tasks register before the checks look them up
            validate(cfg, command)
            module = importlib.import_module(COMMANDS[command])
            # sarl eval run=DIR: a trained run's settings are the defaults, so it needs what was given
            summary = module.run(cfg, overrides) if command == "eval" else module.run(cfg)
    except (ConfigError, RunDirError) as err:
        print(f"sarl {command}: {err}", file=sys.stderr)
        return 2
    except RunInterrupted as err:
        print(f"sarl {command}: {err}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(
            f"sarl {command}: stopped at once (interrupted twice, or the command has no safe point); "
            "a training run keeps its last checkpoint",
            file=sys.stderr,
        )
        return 130
    print(json.dumps({k: summary.get(k) for k in ("command", "task", "method", "seed", "final_success_rate")}))
    if not summary.get("dry_run"):  # a dry run lists runs and writes nothing
        print(f"wrote {cfg.out}/summary.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
