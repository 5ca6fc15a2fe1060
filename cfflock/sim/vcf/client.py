"""Driving a virtual fleet from another process: start and stop `cfflock vcf`, read its ground truth, inject
faults and reboot drones over its truth/control socket (docs/vcf.md, "Truth and control channel").

Why a separate module: tests and benchmarks run the fleet in a subprocess (in-process, the GIL halves the
log rate), and these helpers need only sockets and subprocess, not the simulation.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from cfflock.sim.vcf.crtp import TRUTH_REQUEST


def control(base_port: int, request: dict[str, Any] | bytes, host: str = "127.0.0.1", timeout: float = 1.0,
            truth_port: int | None = None) -> dict[str, Any]:
    """Send one request to a fleet's truth/control socket (default port base_port-1) and return the reply."""
    data = request if isinstance(request, bytes) else json.dumps(request).encode()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout)
        s.sendto(data, (host, truth_port if truth_port is not None else base_port - 1))
        reply, _ = s.recvfrom(65535)
    return json.loads(reply)


def query_truth(base_port: int, host: str = "127.0.0.1", timeout: float = 1.0) -> dict[str, Any]:
    """Ground truth of a fleet in another process: t, pos, vel, mode, locked, crashes, supervisor, link."""
    return control(base_port, TRUTH_REQUEST, host, timeout)


def inject_remote(base_port: int, drone: int | str | None, kind: str, host: str = "127.0.0.1",
                  **kw: float) -> dict[str, Any]:
    """`VirtualFleet.inject` on a fleet in another process (kind: link_drop, silent_link, latency_spike,
    packet_loss)."""
    return control(base_port, {"op": "inject", "drone": drone, "kind": kind, **kw}, host)


def reboot_remote(base_port: int, drone: int | str, host: str = "127.0.0.1") -> dict[str, Any]:
    """`VirtualFleet.reboot` on a fleet in another process: clears every latch, params and log blocks."""
    return control(base_port, {"op": "reboot", "drone": drone}, host)


def free_base_port(count: int, host: str = "127.0.0.1", tries: int = 100) -> int:
    """A base port with base-1 .. base+count-1 all free now (below the ephemeral range, to avoid clients)."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(tries):
        base = rng.randrange(20001, 32000 - count)
        socks = []
        try:
            for port in range(base - 1, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((host, port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {count + 1} consecutive free UDP ports found")


def spawn_fleet(count: int, base_port: int | None = None, extra_args: Sequence[str] = (),
                timeout: float = 20.0, host: str = "127.0.0.1",
                env: Mapping[str, str] | None = None) -> tuple[subprocess.Popen, list[str]]:
    """Run `cfflock vcf` in a subprocess, wait for "ready", return (process, uris).

    ``base_port=None`` picks free ports. ``env`` is the subprocess's environment (default: this one; tests
    pass one that imports their checkout). The process carries ``base_port`` and ``output`` (its stdout and
    stderr lines, drained on threads so it never blocks) as attributes. Stop it with `stop_fleet`.
    """
    base = free_base_port(count, host) if base_port is None else int(base_port)
    cmd = [sys.executable, "-m", "cfflock.cli", "vcf", "--count", str(count), "--base-port", str(base),
           "--host", host, *extra_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1,
                            env=None if env is None else dict(env))
    output: list[str] = []
    ready = threading.Event()

    def drain(stream: Any) -> None:
        for line in stream:
            output.append(line.rstrip("\n"))
            if line.strip() == "ready":
                ready.set()
        ready.set()  # EOF: the process died

    for stream in (proc.stdout, proc.stderr):
        threading.Thread(target=drain, args=(stream,), daemon=True).start()
    proc.base_port = base  # type: ignore[attr-defined]
    proc.output = output  # type: ignore[attr-defined]
    if not ready.wait(timeout) or proc.poll() is not None or "ready" not in output:
        stop_fleet(proc)
        raise RuntimeError(f"cfflock vcf did not start: {' | '.join(output[-10:])}")
    uris = [w[1] for w in (line.split() for line in output) if len(w) == 2 and w[1].startswith("udp://")
            and w[0] != "truth"][:count]
    return proc, uris


def stop_fleet(proc: subprocess.Popen, timeout: float = 3.0) -> None:
    """SIGTERM, then SIGKILL if it does not exit."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
