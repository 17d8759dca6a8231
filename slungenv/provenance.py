"""What produced a result: package versions, CPU, the project's commit, and the lock.

Every results file (``metrics.json``, ``results.json``, bench JSON, a training run's
``config.yml`` and ``summary.json``) records :func:`provenance`. ``python -m slungenv info``
prints it and says whether the installed packages are the ones in ``requirements/lock.txt``.

Versions are read from the installed distributions' metadata, so nothing heavy (torch) is
imported to record them.
"""

from __future__ import annotations

import functools
import platform
import re
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

# The packages whose versions decide a result's numbers (distribution names).
RECORDED = (
    "numpy",
    "mujoco",
    "torch",
    "stable-baselines3",
    "gymnasium",
    "osqp",
    "scipy",
    "numba",
    "llvmlite",
    "slungenv",
)

ROOT = Path(__file__).resolve().parent.parent  # the source checkout, when installed from one
LOCK = ROOT / "requirements" / "lock.txt"


def canonical(name: str) -> str:
    """PEP 503 normalised distribution name (``Stable_Baselines3`` -> ``stable-baselines3``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def installed_version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, str | None]:
    """Python and the :data:`RECORDED` packages (``None`` where one is not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for dist in RECORDED:
        out[dist.replace("-", "_")] = installed_version(dist)
    return out


@functools.cache
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else what :mod:`platform` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Hardware", "cpu model") and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


# Instruction-set extensions that change which float kernels numpy, BLAS, torch and libm run.
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_vnni", "amx_tile", "asimd", "sve")


@functools.cache
def cpu_features() -> tuple[str, ...]:
    """The :data:`ISA_FLAGS` this CPU reports (``/proc/cpuinfo`` flags; empty elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return ()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            have = set(value.split())
            return tuple(f for f in ISA_FLAGS if f in have)
    return ()


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_state() -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout the package runs from.

    ``dirty`` counts modified tracked files and untracked files that git does not ignore; it is
    None outside a git checkout (an installed wheel)."""
    top = _git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != ROOT:
        return {"commit": None, "dirty": None}
    status = _git("status", "--porcelain")
    return {"commit": _git("rev-parse", "HEAD"), "dirty": None if status is None else bool(status)}


def read_lock(path: str | Path | None = None) -> dict[str, str]:
    """``{canonical name: version}`` of a ``name==version`` lock file (default :data:`LOCK`;
    comments ignored)."""
    path = LOCK if path is None else path
    pins: dict[str, str] = {}
    for n, raw in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line or line.startswith("-"):
            continue
        name, sep, version = line.partition("==")
        if not sep or not name.strip() or not version.strip():
            raise ValueError(f"{path}:{n}: expected NAME==VERSION, got {raw!r}")
        pins[canonical(name.split("[", 1)[0].strip())] = version.split(";", 1)[0].strip()
    return pins


def lock_status(path: str | Path | None = None) -> dict[str, Any]:
    """Compare the installed distributions with the lock.

    Returns ``{"lock": path or None, "matches": bool or None, "differ": {name: [locked,
    installed]}}``; ``installed`` is None for a locked package that is missing. Packages
    installed beyond the lock (a user's own) are not counted."""
    path = Path(LOCK if path is None else path)
    if not path.is_file():
        return {"lock": None, "matches": None, "differ": {}}
    differ: dict[str, list[str | None]] = {}
    for name, locked in read_lock(path).items():
        have = installed_version(name)
        # A pin without a local label matches any local build of it (PEP 440): 2.13.0+cpu.
        if have is None or (have != locked and ("+" in locked or have.split("+")[0] != locked)):
            differ[name] = [locked, have]
    return {"lock": str(path), "matches": not differ, "differ": differ}


def provenance() -> dict[str, Any]:
    """The record every results file carries: versions, CPU, platform, commit, lock match."""
    lock = lock_status()
    return {
        "versions": versions(),
        "cpu": cpu_model(),
        "cpu_features": list(cpu_features()),
        "platform": platform.platform(),
        "git": git_state(),
        "lock_matches": lock["matches"],
    }


__all__ = [
    "LOCK",
    "RECORDED",
    "canonical",
    "cpu_features",
    "cpu_model",
    "git_state",
    "installed_version",
    "lock_status",
    "provenance",
    "read_lock",
    "versions",
]
