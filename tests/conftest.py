"""Shared test paths and helpers: the repository root, the missions, and a CLI runner that always imports
this checkout's cfflock (subprocesses get it on PYTHONPATH, whatever is installed)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


def pytest_configure(config: pytest.Config) -> None:
    """A cold numba cache is compiled once, here, before any worker starts (two processes side by side, about
    25 s on 2 cores): not once per xdist worker, and never inside a test that captures its output."""
    if hasattr(config, "workerinput"):
        return  # an xdist worker: the controller warmed the cache before it started
    from cfflock import kernel_cache

    if kernel_cache.cold():
        t0 = __import__("time").monotonic()
        ok = kernel_cache.warm_up()
        print(f"\nnumba kernels compiled into the cache in {__import__('time').monotonic() - t0:.0f} s"
              + ("" if ok else " (a group failed: it compiles on import)"), flush=True)


def cli_env(**extra: str) -> dict[str, str]:
    """The environment for a `python -m cfflock.cli` subprocess: this checkout first on the path."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, **extra}


def run_cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """Run `cfflock ARGS` in a subprocess from the repository root; text output captured."""
    return subprocess.run([sys.executable, "-m", "cfflock.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=kw.pop("cwd", ROOT), env=kw.pop("env", cli_env()), **kw)


@pytest.fixture
def missions() -> Path:
    return MISSIONS
