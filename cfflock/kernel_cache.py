"""Whether the numba kernels' cache is warm, without compiling anything: so the CLI says "compiling" only
when numba will really compile (a cache miss), not whenever a warm start on a busy machine takes 2 s.

Numba keeps one index file per cached function, named `<module>.<qualname>-<first line>.py<XY>.nbi`, in the
directory its cache locator picks (NUMBA_CACHE_DIR, the source's `__pycache__`, or a per-user cache), and
recompiles when the source file is newer than what the index was written for. This reads the package's
sources for `cache=True` kernels (their decorator's line is the function's first line) and looks for each
index with numba's own locators; no kernel module is imported.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

PACKAGE = Path(__file__).resolve().parent
#: the kernel modules in two groups of about equal cold compile time (on 2 cores: 24 s for both at once, 50 s
#: one after the other); each process imports its group and writes numba's cache for the next import
GROUPS = (("cfflock.controller.kernel", "cfflock.metrics", "cfflock.safety.rules"),
          ("cfflock.landing_spots", "cfflock.landing", "cfflock.log.fastjson", "cfflock.sim.kernels"))


def _cached_kernels(path: Path) -> list[tuple[str, int]]:
    """(qualname, first line) of every top-level function decorated with a numba jit, an explicit signature
    and `cache=True`: numba compiles those at import, which is the wait the notice is for (a kernel without a
    signature compiles when first called, an `inline="always"` one never on its own)."""
    out = []
    for node in ast.parse(path.read_text()).body:
        if not isinstance(node, ast.FunctionDef):
            continue
        for dec in node.decorator_list:
            call = dec if isinstance(dec, ast.Call) else None
            func = getattr(call, "func", None)
            name = getattr(func, "id", None) or getattr(func, "attr", None)
            cached = call is not None and bool(call.args) and any(
                k.arg == "cache" and getattr(k.value, "value", False) for k in call.keywords)
            if name in ("njit", "jit") and cached:
                out.append((node.name, node.decorator_list[0].lineno))
                break
    return out


def cold(package: Path = PACKAGE) -> bool | None:
    """True if some cached kernel of the package has no index, or one older than its source: numba will
    compile at import. False if every one is there. None if it cannot tell (numba's locators changed)."""
    try:
        from numba.core.caching import CacheImpl
    except ImportError:
        return None
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    for src in sorted(package.rglob("*.py")):
        text = src.read_text()
        if "cache=True" not in text or "jit" not in text:
            continue
        for qualname, line in _cached_kernels(src):
            fake = SimpleNamespace(__code__=SimpleNamespace(co_firstlineno=line), __qualname__=qualname)
            locator = None
            for cls in CacheImpl._locator_classes:  # numba's own order: the first that applies is used
                try:
                    locator = cls.from_function(fake, str(src))
                except Exception:  # noqa: BLE001 - a locator that cannot handle the fake: try the next
                    locator = None
                if locator is not None:
                    break
            if locator is None:
                return None
            index = Path(locator.get_cache_path()) / f"{src.stem}.{qualname}-{line}.{tag}.nbi"
            if not index.exists() or index.stat().st_mtime < src.stat().st_mtime:
                return True
    return False


def warm_up(groups: tuple[tuple[str, ...], ...] = GROUPS) -> bool:
    """Compile the kernels into numba's cache in one process per group, side by side (a cold start's wait
    halved on 2 cores); True if every process succeeded. Whatever is left compiles at the next import."""
    path = (str(PACKAGE.parent), os.environ.get("PYTHONPATH", ""))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in path if p)}
    procs = [subprocess.Popen([sys.executable, "-c", "import " + ", ".join(g)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) for g in groups]
    return all(p.wait() == 0 for p in procs)
