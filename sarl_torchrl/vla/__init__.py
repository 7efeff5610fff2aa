"""Low-level language-conditioned policies behind one interface (:class:`VLA`).

Names are imported on first use, so that the protocol modules (:mod:`.wire`,
:mod:`.policy_server`) load without torch or TorchRL, in another environment (a LeRobot or
openpi install serving its policy with them).
"""

import importlib

_LAZY = {"VLA": ".base", "NOISE_KEY": ".base", "CHUNK_KEY": ".base", "SkillVLA": ".skill"}
__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
