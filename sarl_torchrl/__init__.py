"""sarl-torchrl: Semantic Action Reinforcement Learning (SARL) on TorchRL and ManiSkill3."""

import os as _os
import platform as _platform

__version__ = "0.2.0.dev0"

#: The widest x86 vector instructions torch's CPU kernels may use, unless the user chose their own
#: (``ATEN_CPU_CAPABILITY`` for ATen's kernels, ``ONEDNN_MAX_CPU_ISA`` for oneDNN's). Both pick the
#: widest the CPU has (AVX-512 on some machines, AVX2 on others), and the widths round differently
#: in the last bit. SARL-Bench runs turn such a bit into a different prompt (a VLM reading a pose
#: near a threshold), so the same command gave other numbers on an AVX-512 machine than on the
#: AVX2 one that made the shipped grid; with AVX2 for both it gives the same
#: (docs/reproducibility.md). They take effect only if torch has run no operation yet; a run's
#: manifest records ATen's width (``environment.torch_cpu_capability``) and both variables.
CPU_ISA = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"}


def _has_avx2() -> bool:
    """Whether the CPU reports AVX2 (Linux); unknown counts as no: ATen would run AVX2 code regardless."""
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and "avx2" in line.split() for line in f)
    except OSError:
        return False


#: The values the user had set before this import (None: unset), recorded in run manifests.
CPU_ISA_FROM_USER = {name: _os.environ.get(name) for name in CPU_ISA}
if _platform.machine().lower() in ("x86_64", "amd64") and _has_avx2():
    for _name, _value in CPU_ISA.items():
        _os.environ.setdefault(_name, _value)
