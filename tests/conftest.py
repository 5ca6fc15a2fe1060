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


#: `CFFLOCK_FULL_GRIDS=1 python -m pytest` flies every grid whole; CI flies the slices (docs/architecture.md, Tests)
FULL_GRIDS = os.environ.get("CFFLOCK_FULL_GRIDS", "") not in ("", "0")


def grid(full: list, ci: list) -> list:
    """A parametrization's cases: `ci` (a slice that still covers every value of every axis) unless
    CFFLOCK_FULL_GRIDS is set, then `full`."""
    assert all(c in full for c in ci), "a CI slice takes its cases from the full grid"
    return full if FULL_GRIDS else ci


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


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With CFFLOCK_TEST_CPU=DIR, each test's CPU (this process and its subprocesses) is appended to
    DIR/<worker>.tsv: scripts/suite_cost.py ranks them. Off by default; costs nothing then."""
    out = os.environ.get("CFFLOCK_TEST_CPU")
    if not out:
        yield
        return
    import resource
    import time

    def cpu() -> float:
        s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime

    c0, w0 = cpu(), time.monotonic()
    yield
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(Path(out) / f"{worker}.tsv", "a") as f:
        f.write(f"{cpu() - c0:.3f}\t{time.monotonic() - w0:.3f}\t{item.nodeid}\n")
