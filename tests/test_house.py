"""The house rules (docs/architecture.md "Layering"), checked on the source: every module has a layer, no
import runs up a layer or round a cycle, the pure rooms import no I/O, and no room outgrows 400 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cfflock"

#: bottom to top; a module may import its own layer or any below. Longest matching prefix wins.
LAYERS: list[tuple[str, ...]] = [
    ("cfflock", "cfflock.errors", "cfflock.vocab", "cfflock.clock"),  # the shared words and time
    ("cfflock.controller", "cfflock.metrics", "cfflock.landing", "cfflock.safety.rules",  # pure arrays
     "cfflock.radio.base"),  # the seam's records and protocols
    ("cfflock.controllers_registry",),  # controllers by name: reads package metadata, imports plug-ins
    ("cfflock.mission",),
    ("cfflock.safety", "cfflock.sim", "cfflock.radio", "cfflock.log", "cfflock.dashboard", "cfflock.terminal"),
    ("cfflock.flight", "cfflock.sim.vcf"),
    ("cfflock.lab",),
    ("cfflock.cli", "cfflock.kernel_cache", "cfflock.__main__"),
]
#: pure functions of arrays: no radio, recorder, CLI, loop, and no time, threads, sockets or files
PURE = ("cfflock.controller", "cfflock.metrics", "cfflock.landing", "cfflock.safety.rules", "cfflock.vocab")
IMPURE_IMPORTS = ("time", "threading", "socket", "subprocess", "os", "pathlib", "io", "cfflock.radio", "cfflock.log",
                  "cfflock.cli", "cfflock.flight", "cfflock.sim", "cfflock.lab", "cfflock.mission", "cflib", "mcap")
MAX_LINES = 400
MAX_LINES_OF = {"cfflock.flight.loop": 320}  # the schedule, the tick order and the way out of a failed tick


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        parts = p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _modules()


def _layer(name: str) -> int:
    best, layer = -1, -1
    for i, prefixes in enumerate(LAYERS):
        for pre in prefixes:
            if (name == pre or name.startswith(pre + ".")) and len(pre) > best:
                best, layer = len(pre), i
    return layer


def _imports(name: str, path: Path) -> set[str]:
    """Every cfflock module this one imports, at module level or inside a function (lazy imports count)."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}  # `from pkg import module`
    return out


def _internal(name: str) -> set[str]:
    return {m for m in _imports(name, MODULES[name]) if m in MODULES and m != name}


def test_every_module_has_a_layer() -> None:
    assert [m for m in MODULES if _layer(m) < 0] == []


def test_no_import_runs_up_a_layer() -> None:
    up = [f"{m} (layer {_layer(m)}) imports {d} (layer {_layer(d)})"
          for m in MODULES for d in sorted(_internal(m)) if _layer(d) > _layer(m)]
    assert up == []


def test_no_import_cycle() -> None:
    graph = {m: {d for d in _internal(m) if not (m.startswith(d + ".") and MODULES[d].name == "__init__.py")}
             for m in MODULES}  # a module's own package face is not a dependency back on it
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, [*stack, d])
        state[m] = 2

    for m in MODULES:
        if m not in state:
            visit(m, [m])
    assert cycles == []


def _is_pure(name: str) -> bool:
    """In a pure room: the room itself or a module inside it (cfflock.controllers_registry is not in
    cfflock.controller)."""
    return any(name == p or name.startswith(p + ".") for p in PURE)


@pytest.mark.parametrize("name", [m for m in MODULES if _is_pure(m)])
def test_pure_rooms_import_no_io(name: str) -> None:
    bad = sorted(i for i in _imports(name, MODULES[name]) if i.split(".")[0] in IMPURE_IMPORTS
                 or i.startswith(tuple(p for p in IMPURE_IMPORTS if "." in p)))
    assert bad == []


def test_no_room_over_its_size() -> None:
    big = {m: n for m, p in MODULES.items()
           if (n := len(p.read_text().splitlines())) > MAX_LINES_OF.get(m, MAX_LINES)}
    assert big == {}


def test_the_command_line_starts_without_the_compiled_kernels() -> None:
    """Building the parser (every command, `--help`, `replay`) must not load numba, scipy or pydantic: they cost
    1.1 s of a `cfflock replay` that needs none of them. The commands that fly load them when they run."""
    import subprocess
    import sys

    code = ("import sys; import cfflock.cli as c; c.build_parser(); "
            "print(sorted(m for m in ('numba', 'scipy', 'pydantic') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_compiling_notice_comes_on_a_cache_miss_only(capsys, monkeypatch) -> None:
    """A cold numba cache compiles a flight's kernels for ~50 s before anything prints: the CLI says so at once.
    A warm start that takes 2 s on a busy machine says nothing (the notice used to land in tests' output)."""
    import time

    from cfflock import kernel_cache
    from cfflock.cli import COMPILING_NOTICE, with_notice

    monkeypatch.setattr(kernel_cache, "cold", lambda: False)
    assert with_notice(lambda: time.sleep(0.3) or 7, 0.05, COMPILING_NOTICE) == 7
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(kernel_cache, "cold", lambda: True)
    assert with_notice(lambda: 8, 5.0, COMPILING_NOTICE) == 8
    assert capsys.readouterr().err == COMPILING_NOTICE + "\n"
    monkeypatch.setattr(kernel_cache, "cold", lambda: None)  # cannot tell: after the bound, as before
    assert with_notice(lambda: time.sleep(0.4) or 9, 0.05, COMPILING_NOTICE) == 9
    assert capsys.readouterr().err == COMPILING_NOTICE + "\n"


def test_the_cache_check_tells_a_cold_cache_from_a_warm_one(tmp_path) -> None:
    """On numba's own locators: an empty NUMBA_CACHE_DIR is cold, the one this session compiled into is not."""
    import os
    import subprocess
    import sys

    code = "from cfflock import kernel_cache; print(kernel_cache.cold())"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cold = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**env, "NUMBA_CACHE_DIR": str(tmp_path / "empty")})
    assert cold.stdout.strip() == "True", cold.stderr
    warm = subprocess.run([sys.executable, "-c", "import cfflock.flight.session, cfflock.log.fastjson; " + code],
                          capture_output=True, text=True, cwd=ROOT, env=env)
    assert warm.stdout.strip() == "False", warm.stderr


def test_the_warm_up_groups_hold_every_module_with_a_compiled_kernel() -> None:
    """Every module with kernels compiled at import is in a warm-up group, or imported by one (house imports)."""
    from cfflock import kernel_cache

    grouped = {m for g in kernel_cache.GROUPS for m in g}
    reached = set(grouped)
    for m in grouped:  # what the groups import, transitively
        todo = [m]
        while todo:
            for dep in _imports(todo[0], MODULES[todo.pop(0)]):
                if dep in MODULES and dep not in reached:
                    reached.add(dep)
                    todo.append(dep)
    with_kernels = {name for name, p in MODULES.items() if "cache=True" in p.read_text() and
                    kernel_cache._cached_kernels(p)}
    assert with_kernels <= reached, with_kernels - reached
