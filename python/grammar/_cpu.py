"""Refuses a CPU older than the one grammar._native was compiled for, before the module loads.

The module is compiled for one x86-64 level (cmake/grammar_arch.cmake; the build writes it into
grammar/_arch.py). On an older CPU its first AVX2 instruction would kill the process with SIGILL,
and Blender with it; this check raises an ImportError naming the missing CPU features instead.
Linux only, like the wheel: the flags come from /proc/cpuinfo.
"""
from __future__ import annotations

import warnings

# The x86-64 psABI levels, in /proc/cpuinfo's names (pni is SSE3; abm carries LZCNT).
_V2 = ("cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3")
LEVELS = {
    "x86-64": (),
    "x86-64-v2": _V2,
    "x86-64-v3": _V2 + ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"),
}
_CPUS = {"x86-64-v2": "SSE4.2 and POPCNT: Intel Nehalem, AMD Bulldozer or later",
         "x86-64-v3": "AVX2 and FMA: Intel Haswell, AMD Excavator or later"}


def missing_features(level: str, cpuinfo: str) -> list[str]:
    """The features of `level` that the first "flags" line of `cpuinfo` (/proc/cpuinfo) lacks."""
    flags = next((line.split(":", 1)[1].split() for line in cpuinfo.splitlines()
                  if line.startswith("flags")), [])
    return [f for f in LEVELS[level] if f not in flags]


def check(level: str | None, cpuinfo_path: str = "/proc/cpuinfo") -> None:
    """Raises ImportError when this CPU cannot run code built for `level`.

    None (a checkout without the build's _arch.py) and levels outside LEVELS ("native": built on
    and for this machine) are not checked."""
    if level not in LEVELS:
        return
    try:
        with open(cpuinfo_path, encoding="utf-8", errors="replace") as f:
            cpuinfo = f.read()
    except OSError as e:
        warnings.warn(f"grammar: cannot read {cpuinfo_path} ({e}); not checking that this CPU "
                      f"runs {level} code", RuntimeWarning, stacklevel=3)
        return
    missing = missing_features(level, cpuinfo)
    if missing:
        raise ImportError(f"grammar's native module needs an {level} CPU ({_CPUS[level]}); "
                          f"this CPU lacks {', '.join(missing)}")
