"""Virtual Crazyflies that real cflib flies over ``udp://`` (docs/vcf.md).

Why: the cflib adapter and the whole ground station must be exercised through real cflib, without
hardware and without a mock of cflib. Each virtual drone is one UDP socket speaking CRTP exactly as
cflib >= 0.1.32's UDP driver expects (one packet per datagram, replies from the bound socket). The
physics and the firmware's safety rules are the in-process mock's `SimFleet`, advanced on a fixed-rate
thread; this module only translates packets into `SimFleet` calls and samples the log variables.

Threads: ``vcf-sim`` advances the fleet at ``sim_rate_hz``; ``vcf-io`` runs one selector over every
drone socket and the truth socket, answers requests, emits log data at each block's period and runs
fault timers. Both take ``_lock`` around the fleet. Run it in its own process (``spawn_fleet``): in the
client's process the GIL halves the delivered log rate.
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import itertools
import json
import math
import os
import random
import selectors
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cfflock.sim.fleet import DroneMode, SimFleet
from cfflock.sim.llc import LLC_MODELS
from cfflock.sim.noise import LpsNoise
from cfflock.sim.vcf import crtp
from cfflock.sim.vcf.crtp import LOG_TOC, PARAM_INDEX, PARAM_TOC

DEFAULT_BASE_PORT = 19850
FAULT_KINDS = ("close", "silent", "delay", "drop")
LINK_TIMEOUT_S = 1.0  # CONFIG_RADIO_ACTIVITY_TIMEOUT_MS: no packet for 1 s → the firmware resets its log blocks
VAR_BASE = 1e-4  # converged kalman position variance (m²)
VAR_RESET = 1.0  # variance right after kalman.resetEstimation=1
VAR_TAU = 1.5 / math.log(VAR_RESET / 1e-3)  # below 0.001 after 1.5 s
LOG_GRID_S = 0.01  # log periods are multiples of 10 ms; estimates are sampled on this grid
HL_GOTO, HL_GOTO2, HL_TAKEOFF2, HL_LAND2, HL_STOP, HL_SET_GROUP_MASK = 4, 12, 7, 8, 3, 0


@dataclass
class _Block:
    ops: list[tuple[int, int]]  # (fetch type, log TOC index)
    period: float = 0.0
    next_t: float = math.inf
    running: bool = False


@dataclass
class _Window:
    kind: str
    t0: float  # monotonic
    t1: float  # monotonic, inf = for good
    value: float = 0.0  # delay seconds / drop rate


@dataclass
class _Drone:
    index: int
    name: str
    port: int
    sock: socket.socket | None = None
    client: tuple[str, int] | None = None
    last_rx: float = -math.inf
    blocks: dict[int, _Block] = field(default_factory=dict)
    params: list[float] = field(default_factory=lambda: [p.default for p in PARAM_TOC])
    var_reset_t: float = -math.inf
    windows: list[_Window] = field(default_factory=list)
    rx: int = 0
    tx: int = 0


def grid_starts(n: int, spacing: float = 0.5) -> np.ndarray:
    """(n,3) ground positions on a square grid centred on the origin (hover9's 3×3 layout for n=9)."""
    cols = max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    out = [((i % cols - (cols - 1) / 2) * spacing, (i // cols - (rows - 1) / 2) * spacing, 0.0) for i in range(n)]
    return np.array(out, float)


def default_fleet(n: int, llc: str = "A", noise: str = "lps", seed: int = 0) -> SimFleet:
    """A SimFleet on the 0.5 m grid with hover9's LPS noise (or none)."""
    ss = np.random.SeedSequence(seed)
    dyn, sens = (np.random.default_rng(s) for s in ss.spawn(2))
    fleet = SimFleet(grid_starts(n), LLC_MODELS[llc], dyn)
    if noise == "lps":
        fleet.sensor = LpsNoise(n, sigma=0.10, sigma_z=0.12, tau=0.3, outlier_rate=0.005, bias=0.04, rng=sens)
    return fleet


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class VirtualFleet:
    """N virtual Crazyflies on ports ``base_port + i``; see the module docstring.

    ``truth_port`` (default ``base_port - 1``, None = off) answers ``b"TRUTH?"`` with the ground truth as
    JSON and JSON control requests (``{"op": "inject"|"reboot"|"truth", ...}``) for tests in another process.
    """

    def __init__(
        self,
        count: int,
        base_port: int = DEFAULT_BASE_PORT,
        host: str = "127.0.0.1",
        fleet: SimFleet | None = None,
        *,
        names: Sequence[str] | None = None,
        truth_port: int | None | str = "auto",
        allow_remote: bool = False,
        sim_rate_hz: float = 200.0,
        link_timeout_s: float | None = LINK_TIMEOUT_S,
        seed: int = 0,
        verbose: bool = False,
    ) -> None:
        if count < 1:
            raise ValueError("count must be >= 1")
        if not allow_remote and not is_loopback(host):
            raise ValueError(f"host {host!r} is not a loopback address (pass allow_remote=True to serve it)")
        self.fleet = fleet if fleet is not None else default_fleet(count, seed=seed)
        if self.fleet.n != count:
            raise ValueError(f"fleet has {self.fleet.n} drones, count is {count}")
        self.count, self.base_port, self.host = count, int(base_port), host
        self.truth_port = self.base_port - 1 if truth_port == "auto" else truth_port
        names = list(names) if names is not None else [f"cf{i + 1:02d}" for i in range(count)]
        self.drones = [_Drone(i, names[i], self.base_port + i) for i in range(count)]
        self.verbose = verbose  # print events (faults, mode changes) on stderr
        self.sim_rate_hz = float(sim_rate_hz)
        self.link_timeout_s = link_timeout_s
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._sel: selectors.BaseSelector | None = None
        self._truth_sock: socket.socket | None = None
        self._t0 = time.monotonic()  # re-based by start(); set here so handle() works on an unstarted fleet
        self._fleet_t0 = self.fleet.t
        self._delayed: list[tuple[float, int, _Drone, bytes]] = []
        self._actions: list[tuple[float, int, Callable[[], None]]] = []  # (monotonic, seq, fn): fault timers
        self._pending: list[tuple[float, int, Callable[[], None]]] = []  # from other threads, moved in by io
        self._seq = itertools.count()
        self._est_t = -math.inf
        self._est = self.fleet.pos.copy()
        self.events: deque[str] = deque(maxlen=1000)  # faults and mode changes, also printed on stderr
        self._modes = self.fleet.mode.copy()

    # ------------------------------------------------------------------ lifecycle
    @property
    def uris(self) -> list[str]:
        return [f"udp://{self.host}:{d.port}" for d in self.drones]

    def start(self) -> VirtualFleet:
        """Bind every socket (OSError names the port), then start the threads."""
        self._sel = selectors.DefaultSelector()
        try:
            for d in self.drones:
                self._open(d)
            if self.truth_port is not None:
                self._truth_sock = self._bind(self.truth_port)
                self._sel.register(self._truth_sock, selectors.EVENT_READ, None)
        except OSError:
            self._close_all()
            raise
        self._t0 = time.monotonic()
        self._fleet_t0 = self.fleet.t
        self._stop.clear()
        self._threads = [threading.Thread(target=self._sim_loop, name="vcf-sim", daemon=True),
                         threading.Thread(target=self._io_loop, name="vcf-io", daemon=True)]
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        self._close_all()

    def __enter__(self) -> VirtualFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _bind(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.host, port))
        except OSError as exc:
            s.close()
            raise OSError(exc.errno, f"cannot bind udp://{self.host}:{port}: {exc.strerror}") from None
        s.setblocking(False)
        return s

    def _open(self, d: _Drone) -> None:
        d.sock = self._bind(d.port)
        assert self._sel is not None
        self._sel.register(d.sock, selectors.EVENT_READ, d)

    def _close(self, d: _Drone) -> None:
        if d.sock is not None:
            if self._sel is not None:
                try:
                    self._sel.unregister(d.sock)
                except (KeyError, ValueError):
                    pass
            d.sock.close()
            d.sock = None
        d.blocks.clear()
        d.client = None

    def _close_all(self) -> None:
        for d in self.drones:
            self._close(d)
        if self._truth_sock is not None:
            self._truth_sock.close()
            self._truth_sock = None
        if self._sel is not None:
            self._sel.close()
            self._sel = None

    # ------------------------------------------------------------------ simulation
    def _fleet_time(self, now: float) -> float:
        return self._fleet_t0 + (now - self._t0)

    def _advance(self, now: float) -> None:
        """Caller holds the lock. Commands act at their arrival time, so advance first."""
        t = self._fleet_time(now)
        if t > self.fleet.t:
            self.fleet.advance_to(t)

    def _sim_loop(self) -> None:
        period = 1.0 / self.sim_rate_hz
        nxt = time.monotonic()
        while not self._stop.wait(max(0.0, nxt - time.monotonic())):
            now = time.monotonic()
            with self._lock:
                self._advance(now)
                changed = np.flatnonzero(self.fleet.mode != self._modes)
                if changed.size:
                    moves = [(int(i), DroneMode(int(self._modes[i])).name, DroneMode(int(self.fleet.mode[i])).name)
                             for i in changed]
                    self._modes = self.fleet.mode.copy()
            if changed.size:
                for i, a, b in moves:
                    self._note(f"{self.drones[i].name} {a} -> {b}")
            nxt += period
            if nxt < now - 0.1:  # fell far behind (suspended): do not spin to catch up
                nxt = now + period

    def _command(self, fn: Callable[[], Any], now: float) -> Any:
        with self._lock:
            self._advance(now)
            return fn()

    def _estimates(self, tq: float) -> np.ndarray:
        """Onboard estimates on the 10 ms grid; caller holds the lock.

        The LPS error is sampled once per grid time for the whole fleet (like MockRadio samples per log
        period), so outlier rates per estimate do not scale with the number of drones or blocks.
        """
        if tq > self._est_t:
            self._est_t = tq
            err = self.fleet.sensor.sample(tq) if self.fleet.sensor is not None else 0.0
            self._est = self.fleet.pos + err
        return self._est

    def _variance(self, d: _Drone, now: float) -> float:
        return max(VAR_BASE, VAR_RESET * math.exp(-(now - d.var_reset_t) / VAR_TAU)) if d.var_reset_t > -math.inf \
            else VAR_BASE

    def _sample(self, d: _Drone, t_due: float, now: float) -> list[float]:
        """Every log variable of drone d, in LOG_TOC order."""
        i, f = d.index, self.fleet
        tq = math.floor(self._fleet_time(t_due) / LOG_GRID_S + 1e-6) * LOG_GRID_S
        with self._lock:
            self._advance(now)
            est = self._estimates(tq)[i]
            vel = f.vel[i].tolist()
            vbat = f.vbat(i)
            sup = f.supervisor_info(i)
            charge = float(f.charge[i])
        x, y, z = est.tolist()
        var = self._variance(d, now)
        low = vbat < d.params[PARAM_INDEX["pm.lowVoltage"]]
        connected = 1.0 if now - d.last_rx < LINK_TIMEOUT_S else 0.0
        return [x, y, z, f.yaw_deg(i), *vel, 0.0, 0.0,
                x * 1000, y * 1000, z * 1000, vel[0] * 1000, vel[1] * 1000, vel[2] * 1000,
                vbat, 3.0 if low else 0.0, max(0.0, min(1.0, charge)) * 100.0, float(sup),
                var, var, var, 35.0, connected]

    # ------------------------------------------------------------------ faults and control
    def inject(self, drone: int | str | None, kind: str, *, duration: float | None = None, magnitude: float = 0.0,
               rate: float = 0.0, at: float = 0.0) -> None:
        """Start fault ``kind`` on one drone (index or name; None = every drone) ``at`` s from now.

        close: the socket closes (cflib sees ICMP refused → connection_lost); reopens after ``duration``.
        silent: bound but mute both ways (no replies, no log data; cflib notices nothing).
        delay: ``magnitude`` s added to everything the drone sends. drop: lose ``rate`` of packets both ways.
        """
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; expected one of {', '.join(FAULT_KINDS)}")
        targets = self.drones if drone is None else [self.drones[self._drone_index(drone)]]
        t0 = time.monotonic() + max(0.0, at)
        t1 = t0 + duration if duration is not None else math.inf
        value = magnitude if kind == "delay" else rate
        for d in targets:
            w = _Window(kind, t0, t1, value)
            self._schedule(t0, lambda d=d, w=w: self._begin(d, w))
            if t1 < math.inf:
                self._schedule(t1, lambda d=d, w=w: self._end(d, w))

    def reboot(self, drone: int | str) -> None:
        """Power cycle one drone: SimFleet.reboot (latches cleared), log blocks and params reset."""
        d = self.drones[self._drone_index(drone)]

        def do() -> None:
            self._command(lambda: self.fleet.reboot(d.index), time.monotonic())
            d.blocks.clear()
            d.params = [p.default for p in PARAM_TOC]
            d.var_reset_t = -math.inf
            self._note(f"{d.name} rebooted")

        self._schedule(time.monotonic(), do)

    def _drone_index(self, drone: int | str) -> int:
        if isinstance(drone, str):
            for d in self.drones:
                if d.name == drone:
                    return d.index
            if drone.isdigit():
                drone = int(drone)
            else:
                raise ValueError(f"no drone named {drone!r}")
        if not 0 <= int(drone) < self.count:
            raise ValueError(f"drone index {drone} out of range 0..{self.count - 1}")
        return int(drone)

    def _schedule(self, t: float, fn: Callable[[], None]) -> None:
        if self._threads and threading.current_thread() is not self._threads[1]:
            with self._lock:  # the io thread moves these into _actions
                self._pending.append((t, next(self._seq), fn))
        else:
            heapq.heappush(self._actions, (t, next(self._seq), fn))

    def _note(self, msg: str) -> None:
        line = f"{time.monotonic() - self._t0:8.3f} {msg}"
        self.events.append(line)
        if self.verbose:
            print(f"vcf: {line}", file=sys.stderr, flush=True)

    def _begin(self, d: _Drone, w: _Window) -> None:
        d.windows.append(w)
        if w.kind == "close":
            self._close(d)
        self._note(f"{d.name} fault {w.kind} begins" + (f" ({w.value:g})" if w.value else ""))

    def _end(self, d: _Drone, w: _Window) -> None:
        if w in d.windows:
            d.windows.remove(w)
        if w.kind == "close" and d.sock is None and not self._active(d, "close"):
            try:
                self._open(d)
            except OSError as exc:
                self._note(f"{d.name} cannot reopen: {exc}")
        self._note(f"{d.name} fault {w.kind} ends")

    @staticmethod
    def _active(d: _Drone, kind: str) -> _Window | None:
        for w in d.windows:
            if w.kind == kind:
                return w
        return None

    def truth(self) -> dict[str, Any]:
        """Ground truth for tests: time, positions, modes, latches, crash counts, link states."""
        now = time.monotonic()
        with self._lock:
            self._advance(now)
            f = self.fleet
            out = {
                "t": f.t,
                "pos": f.pos.tolist(),
                "vel": f.vel.tolist(),
                "mode": [DroneMode(int(m)).name for m in f.mode],
                "locked": f.locked.tolist(),
                "crashes": f.crashes.tolist(),
                "supervisor": [f.supervisor_info(i) for i in range(f.n)],
                "vbat": f.vbats().tolist(),
            }
        out["link"] = [("closed" if d.sock is None else "silent" if self._active(d, "silent") else "open")
                       for d in self.drones]
        out["client"] = [d.client is not None and now - d.last_rx < LINK_TIMEOUT_S for d in self.drones]
        out["blocks"] = [sorted(b for b, blk in list(d.blocks.items()) if blk.running) for d in self.drones]
        out["names"] = [d.name for d in self.drones]
        return out

    def _on_control(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            if data.strip() == b"TRUTH?":
                reply: dict[str, Any] = self.truth()
            else:
                req = json.loads(data)
                op = req.get("op")
                if op == "truth":
                    reply = self.truth()
                elif op == "inject":
                    self.inject(req.get("drone"), req["kind"], duration=req.get("duration"),
                                magnitude=float(req.get("magnitude", 0.0)), rate=float(req.get("rate", 0.0)),
                                at=float(req.get("at", 0.0)))
                    reply = {"ok": True}
                elif op == "reboot":
                    self.reboot(req["drone"])
                    reply = {"ok": True}
                else:
                    reply = {"ok": False, "error": f"unknown op {op!r}"}
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": str(exc)}
        if self._truth_sock is not None:
            try:
                self._truth_sock.sendto(json.dumps(reply).encode(), addr)
            except OSError:
                pass

    # ------------------------------------------------------------------ io thread
    def _io_loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if self._pending:
                with self._lock:
                    moved, self._pending = self._pending, []
                for item in moved:
                    heapq.heappush(self._actions, item)
            while self._actions and self._actions[0][0] <= now:
                heapq.heappop(self._actions)[2]()
            while self._delayed and self._delayed[0][0] <= now:
                _, _, d, data = heapq.heappop(self._delayed)
                self._sendto(d, data)
            nxt = now + 0.02
            for d in self.drones:
                nxt = min(nxt, self._emit_logs(d, now))
            if self._actions:
                nxt = min(nxt, self._actions[0][0])
            if self._delayed:
                nxt = min(nxt, self._delayed[0][0])
            sel = self._sel
            if sel is None:
                return
            for key, _ in sel.select(max(0.0, nxt - time.monotonic())):
                self._drain(key.fileobj, key.data)  # type: ignore[arg-type]

    def _drain(self, sock: socket.socket, d: _Drone | None) -> None:
        for _ in range(64):
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # closed under us, or an ICMP error from a previous send
            now = time.monotonic()
            if d is None:
                self._on_control(data, addr)
                continue
            if d.sock is not sock or self._active(d, "silent"):
                continue
            drop = self._active(d, "drop")
            if drop is not None and self._rng.random() < drop.value:
                continue
            d.client, d.last_rx = addr, now
            d.rx += 1
            try:
                replies = self.handle(d, data, now)
            except (struct.error, IndexError, ValueError) as exc:
                self._note(f"{d.name} malformed packet {data.hex()}: {exc}")
                continue
            for r in replies:
                self._send(d, r, now)

    def _send(self, d: _Drone, data: bytes, now: float) -> None:
        if self._active(d, "silent"):
            return
        drop = self._active(d, "drop")
        if drop is not None and self._rng.random() < drop.value:
            return
        delay = self._active(d, "delay")
        if delay is not None and delay.value > 0:
            heapq.heappush(self._delayed, (now + delay.value, next(self._seq), d, data))
            return
        self._sendto(d, data)

    def _sendto(self, d: _Drone, data: bytes) -> None:
        if d.sock is None or d.client is None:
            return
        try:
            d.sock.sendto(data, d.client)
            d.tx += 1
        except OSError:
            pass  # the client's socket is gone; the firmware would not know either

    def _emit_logs(self, d: _Drone, now: float) -> float:
        """Send every due log packet of drone d; return when the next one is due."""
        if not d.blocks:
            return math.inf
        if self.link_timeout_s is not None and now - d.last_rx > self.link_timeout_s:
            d.blocks.clear()  # the firmware resets every log block on link loss (log.c)
            return math.inf
        nxt = math.inf
        for bid, b in d.blocks.items():
            if not b.running:
                continue
            if b.next_t <= now:
                values = self._sample(d, b.next_t, now)
                ts = int((b.next_t - self._t0) * 1000.0)
                types = [t for t, _ in b.ops]
                pkt = crtp.packet(crtp.PORT_LOG, 2, crtp.log_data(bid, ts, types, [values[k] for _, k in b.ops]))
                self._send(d, pkt, now)
                b.next_t += b.period
                if b.next_t <= now:  # more than a period late: skip rather than burst
                    b.next_t = now + b.period
            nxt = min(nxt, b.next_t)
        return nxt

    # ------------------------------------------------------------------ protocol
    def handle(self, d: _Drone, data: bytes, now: float) -> list[bytes]:
        """Replies (whole datagrams) to one datagram from the client; may call into the fleet."""
        port, chan, p = crtp.split(data)
        P = crtp.packet
        if port == crtp.PORT_LINK:
            if chan == 0:
                return [data]  # echo (cflib's ping, for latency)
            if chan == 1 and p[:1] == b"\0":
                return [P(15, 1, crtp.LINK_SOURCE)]
            if chan == 3:
                return [P(15, 3)]  # null packet: answer so scan_interfaces finds us
            return []
        if port == crtp.PORT_PLATFORM:
            if chan == 1 and p[:1] == b"\0":
                return [P(13, 1, bytes([0, crtp.PROTOCOL_VERSION]))]
            if chan == 0 and p[:1] == b"\x01":  # legacy arming request
                return [P(13, 0, bytes([1, p[1] if len(p) > 1 else 0, 1]))]
            if chan == 0 and p[:1] == b"\x02":  # legacy crash recovery
                return [P(13, 0, bytes([2, 1, int(not self.fleet.locked[d.index])]))]
            return []
        if port == crtp.PORT_LOG:
            return self._handle_log(d, chan, p, now)
        if port == crtp.PORT_PARAM:
            return self._handle_param(d, chan, p, now)
        if port == crtp.PORT_MEM:
            if chan == 0 and p[:1] == b"\x01":
                return [P(4, 0, bytes([1, 0]))]  # zero memories
            return []
        if port == crtp.PORT_GENERIC_COMMANDER:
            self._handle_generic(d, chan, p, now)
            return []
        if port == crtp.PORT_COMMANDER and chan == 0 and len(p) >= 14:
            thrust = struct.unpack_from("<fffH", p)[3]
            if thrust == 0:  # zero thrust (close_link sends it): motors off now
                self._command(lambda: self.fleet.stop_setpoint(d.index), now)
            return []  # attitude flight is not modelled
        if port == crtp.PORT_HL_COMMANDER and chan == 0 and p:
            return self._handle_hl(d, p, now)
        if port == crtp.PORT_SUPERVISOR:
            return self._handle_supervisor(d, chan, p, now)
        if port == crtp.PORT_LOCALIZATION and chan == 1 and p:
            if p[0] == 3:
                self._command(lambda: self.fleet.emergency_stop(d.index), now)
            elif p[0] == 4:
                self._command(lambda: self.fleet.estop_watchdog(d.index), now)
        return []

    def _handle_log(self, d: _Drone, chan: int, p: bytes, now: float) -> list[bytes]:
        P = crtp.packet
        if chan == 0:
            if p[:1] == bytes([crtp.TOC_INFO_V2]):
                return [P(5, 0, crtp.toc_info_v2("log"))]
            if p[:1] == bytes([crtp.TOC_ITEM_V2]) and len(p) >= 3:
                item = crtp.toc_item_v2("log", struct.unpack_from("<H", p, 1)[0])
                return [P(5, 0, item)] if item is not None else []
            return []
        if chan != 1 or not p:
            return []
        cmd = p[0]
        if cmd == crtp.LOG_RESET:
            d.blocks.clear()
            return [P(5, 1, bytes([cmd, 0, 0]))]
        if len(p) < 2:
            return []
        bid = p[1]
        err = 0
        if cmd in (crtp.LOG_CREATE_V2, crtp.LOG_APPEND_V2):
            if cmd == crtp.LOG_CREATE_V2:
                if bid in d.blocks:
                    err = crtp.EEXIST
                elif len(d.blocks) >= crtp.LOG_MAX_BLOCKS:
                    err = crtp.ENOMEM
                else:
                    err = self._append_ops(d, _Block([]), p[2:], new_id=bid)
            elif bid not in d.blocks:
                err = crtp.ENOENT
            else:
                err = self._append_ops(d, d.blocks[bid], p[2:])
        elif cmd == crtp.LOG_START and len(p) >= 3:
            b = d.blocks.get(bid)
            if b is None:
                err = crtp.ENOENT
            else:
                b.period = max(1, p[2]) * 0.01
                b.next_t = now + b.period
                b.running = True
        elif cmd == crtp.LOG_STOP:
            b = d.blocks.get(bid)
            if b is None:
                err = crtp.ENOENT
            else:
                b.running = False
        elif cmd == crtp.LOG_DELETE:
            err = 0 if d.blocks.pop(bid, None) is not None else crtp.ENOENT
        else:
            err = crtp.ENOEXEC  # v1 create/append (cflib uses v2 with protocol >= 4) and unknown commands
        return [P(5, 1, bytes([cmd, bid, err]))]

    def _append_ops(self, d: _Drone, b: _Block, raw: bytes, new_id: int | None = None) -> int:
        """Add (type, id u16) triples to a block, checking them all first (no partial append)."""
        if len(raw) % 3:
            return crtp.ENOEXEC
        ops = []
        for k in range(0, len(raw), 3):
            t, vid = raw[k], struct.unpack_from("<H", raw, k + 1)[0]
            if vid >= len(LOG_TOC):
                return crtp.ENOENT
            fetch = t & 0x0F
            if fetch not in crtp.LOG_TYPES:
                return crtp.ENOEXEC
            ops.append((fetch, vid))
        if crtp.log_block_size([t for t, _ in b.ops + ops]) > crtp.LOG_MAX_LEN:
            return crtp.E2BIG
        if sum(len(x.ops) for x in d.blocks.values()) + len(ops) > crtp.LOG_MAX_OPS:
            return crtp.ENOMEM
        b.ops.extend(ops)
        if new_id is not None:
            d.blocks[new_id] = b
        return 0

    def _handle_param(self, d: _Drone, chan: int, p: bytes, now: float) -> list[bytes]:
        P = crtp.packet
        if chan == 0:
            if p[:1] == bytes([crtp.TOC_INFO_V2]):
                return [P(2, 0, crtp.toc_info_v2("param"))]
            if p[:1] == bytes([crtp.TOC_ITEM_V2]) and len(p) >= 3:
                item = crtp.toc_item_v2("param", struct.unpack_from("<H", p, 1)[0])
                return [P(2, 0, item)] if item is not None else []
            return []
        if len(p) < 2:
            return []
        pid = struct.unpack_from("<H", p)[0]
        if pid >= len(PARAM_TOC):
            return []
        var = PARAM_TOC[pid]
        if chan == 1:  # read: [id, status 0, value]
            return [P(2, 1, p[:2] + b"\0" + crtp.pack_param(var, d.params[pid]))]
        if chan == 2:  # write: apply, echo
            if var.readonly:
                return []
            value = crtp.unpack_param(var, p[2:])
            d.params[pid] = value
            self._param_side_effect(d, var.full, value, now)
            echo = P(2, 2, p[:2] + crtp.pack_param(var, value))
            if var.full == "kalman.resetEstimation" and value:
                d.params[pid] = 0  # the estimator clears the flag once it has reset
            return [echo]
        return []

    def _param_side_effect(self, d: _Drone, name: str, value: float, now: float) -> None:
        if name == "kalman.resetEstimation" and value:
            d.var_reset_t = now
        elif name == "stabilizer.stop" and value:
            self._command(lambda: self.fleet.emergency_stop(d.index), now)

    def _hold_target(self, i: int) -> np.ndarray:
        """Where a velocity/hover set-point holds the drone: its streamed reference, else where it is."""
        f = self.fleet
        if f.mode[i] in (DroneMode.STREAM, DroneMode.LEVEL_OUT):
            return f.reference()[i]
        return f.pos[i].copy()

    def _handle_generic(self, d: _Drone, chan: int, p: bytes, now: float) -> None:
        i, f = d.index, self.fleet
        if not p:
            return
        if chan == 1:
            if p[0] == 0:
                self._command(lambda: f.notify_setpoint_stop(i), now)
            return
        if chan != 0:
            return
        typ = p[0]
        if typ == 7:
            x, y, z, yaw = struct.unpack_from("<ffff", p, 1)
            self._command(lambda: f.position_setpoint(i, np.array([x, y, z]), yaw), now)
        elif typ == 0:
            self._command(lambda: f.stop_setpoint(i), now)
        elif typ == 8:  # velocity world: hold position (velocity flight is not modelled)
            struct.unpack_from("<ffff", p, 1)
            self._command(lambda: f.position_setpoint(i, self._hold_target(i), 0.0), now)
        elif typ == 10:  # hover: hold xy, fly to zdistance
            zdist = struct.unpack_from("<ffff", p, 1)[3]

            def hover() -> None:
                tgt = self._hold_target(i)
                tgt[2] = zdist
                f.position_setpoint(i, tgt, 0.0)

            self._command(hover, now)

    def _in_group(self, d: _Drone, group: int) -> bool:
        return group == 0 or bool(group & int(d.params[PARAM_INDEX["hlCommander.groupmask"]]))

    def _handle_hl(self, d: _Drone, p: bytes, now: float) -> list[bytes]:
        i, f = d.index, self.fleet
        cmd = p[0]
        if cmd in (HL_TAKEOFF2, HL_LAND2):
            _, grp, h, _yaw, _cur, dur = struct.unpack_from("<BBff?f", p)
            if self._in_group(d, grp):
                fn = f.hl_takeoff if cmd == HL_TAKEOFF2 else f.hl_land
                self._command(lambda: fn(i, h, dur), now)
        elif cmd == HL_STOP:
            if self._in_group(d, p[1] if len(p) > 1 else 0):
                self._command(lambda: f.hl_stop(i), now)
        elif cmd in (HL_GOTO2, HL_GOTO):
            if cmd == HL_GOTO2:
                _, grp, rel, _lin, x, y, z, _yaw, dur = struct.unpack_from("<BBBBfffff", p)
            else:
                _, grp, rel, x, y, z, _yaw, dur = struct.unpack_from("<BBBfffff", p)
            if self._in_group(d, grp):

                def goto() -> None:
                    goal = np.array([x, y, z])
                    if rel:
                        goal += f.reference()[i] if f.mode[i] == DroneMode.HL else f.pos[i]
                    f.hl_goto(i, goal, dur)

                self._command(goto, now)
        elif cmd == HL_SET_GROUP_MASK and len(p) >= 2:
            d.params[PARAM_INDEX["hlCommander.groupmask"]] = p[1]
        # start_trajectory(2), define_trajectory, spiral: accepted and ignored (no trajectory memory)
        return [crtp.packet(8, 0, bytes([cmd, 0, 0, 0]))]

    def _handle_supervisor(self, d: _Drone, chan: int, p: bytes, now: float) -> list[bytes]:
        i, f = d.index, self.fleet
        if not p:
            return []
        cmd = p[0]
        P = crtp.packet
        if chan == 0:
            bits = self._command(lambda: f.supervisor_info(i), now)
            if cmd == 0x0C:
                return [P(9, 0, bytes([0x8C]) + struct.pack("<H", bits))]
            if 0x01 <= cmd <= 0x0B:
                return [P(9, 0, bytes([0x80 | cmd, (bits >> (cmd - 1)) & 1]))]
            return []
        if chan == 1:
            if cmd == 0x01:  # arm: the CF2.1 auto-arms; report armed unless locked
                ok = not bool(f.locked[i])
                return [P(9, 1, bytes([0x81, int(ok), int(ok)]))]
            if cmd == 0x02:  # crash recovery: a lock needs a reboot
                ok = not bool(f.locked[i])
                return [P(9, 1, bytes([0x82, 1, int(ok)]))]
            if cmd == 0x03:
                self._command(lambda: f.emergency_stop(i), now)
            elif cmd == 0x04:
                self._command(lambda: f.estop_watchdog(i), now)
        return []


# ---------------------------------------------------------------------- client-side helpers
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
    return control(base_port, b"TRUTH?", host, timeout)


def inject_remote(base_port: int, drone: int | str | None, kind: str, host: str = "127.0.0.1",
                  **kw: float) -> dict[str, Any]:
    """`VirtualFleet.inject` on a fleet in another process."""
    return control(base_port, {"op": "inject", "drone": drone, "kind": kind, **kw}, host)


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
                timeout: float = 20.0, host: str = "127.0.0.1") -> tuple[subprocess.Popen, list[str]]:
    """Run `cfflock vcf` in a subprocess, wait for "ready", return (process, uris).

    ``base_port=None`` picks free ports. The process carries ``base_port`` and ``output`` (its stdout and
    stderr lines, drained on threads so it never blocks) as attributes. Stop it with `stop_fleet`.
    """
    base = free_base_port(count, host) if base_port is None else int(base_port)
    cmd = [sys.executable, "-m", "cfflock.cli", "vcf", "--count", str(count), "--base-port", str(base),
           "--host", host, *extra_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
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


# ---------------------------------------------------------------------- CLI
def parse_fault(spec: str) -> tuple[float, str | None, str, dict[str, float]]:
    """`kind@t[:drone][:key=value,...]` → (t, drone or None, kind, {duration, magnitude, rate})."""
    try:
        head, *rest = spec.split(":")
        kind, t = head.split("@")
        drone: str | None = None
        kw: dict[str, float] = {}
        for part in rest:
            if "=" in part:
                for kv in part.split(","):
                    k, v = kv.split("=")
                    if k not in ("duration", "magnitude", "rate"):
                        raise ValueError(k)
                    kw[k] = float(v)
            elif part:
                drone = part
        if kind not in FAULT_KINDS:
            raise ValueError(kind)
        return float(t), drone, kind, kw
    except ValueError:
        raise ValueError(f"--fault {spec!r}: expected kind@t[:drone][:key=value,...] with kind one of "
                         f"{', '.join(FAULT_KINDS)}, e.g. close@10:cf03 or drop@5:rate=0.3,duration=2") from None


class UsageError(Exception):
    """A user mistake: one line on stderr, exit 2 (not cfflock.cli's class: under `python -m cfflock.cli` the
    CLI module is __main__, so an exception class imported from cfflock.cli would not be caught there)."""


def cmd_vcf(args: argparse.Namespace) -> int:
    try:
        return _run_vcf(args)
    except UsageError as exc:
        print(f"cfflock: error: {exc}", file=sys.stderr)
        return 2


def _run_vcf(args: argparse.Namespace) -> int:
    if not args.allow_remote and not is_loopback(args.host):
        raise UsageError(f"--host {args.host} is not loopback; add --allow-remote to serve other machines")
    names = None
    if args.mission:
        from cfflock.mission import load_mission
        from cfflock.sim.radio import build_fleet

        m = load_mission(args.mission, llc=args.llc, seed=args.seed)
        count = args.count if args.count is not None else m.n
        if count != m.n:
            raise UsageError(f"--count {count} but mission {m.name} has {m.n} drones")
        seed = m.spec.sim.seed if args.seed is None else args.seed
        fleet = build_fleet(m, np.random.default_rng(seed))
        if args.noise == "none":
            fleet.sensor = None
        names = [d.id for d in m.drones]
        udp = [d.uri for d in m.drones if d.uri.startswith("udp://")]
        if args.base_port is None and len(udp) == m.n:
            args.base_port = int(udp[0].rsplit(":", 1)[1])
    else:
        count = args.count if args.count is not None else 9
        seed = args.seed if args.seed is not None else 0
        fleet = default_fleet(count, llc=args.llc or "A", noise=args.noise or "lps", seed=seed)
    if args.base_port is None:
        args.base_port = DEFAULT_BASE_PORT
    try:
        faults = [parse_fault(s) for s in args.fault or []]
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        vf = VirtualFleet(count, args.base_port, args.host, fleet, names=names, allow_remote=args.allow_remote,
                          seed=seed, link_timeout_s=None if args.link_timeout <= 0 else args.link_timeout,
                          verbose=not args.quiet)
        for _, drone, _, _ in faults:
            if drone is not None:
                vf._drone_index(drone)
        vf.start()
    except (OSError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if args.mission and [d.uri for d in m.drones] != vf.uris:
        print(f"vcf: warning: the mission's URIs are not {vf.uris[0]}...; `cfflock fly` will not find these drones",
              file=sys.stderr)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for t, drone, kind, kw in faults:
            vf.inject(drone, kind, at=t, duration=kw.get("duration"), magnitude=kw.get("magnitude", 0.0),
                      rate=kw.get("rate", 0.0))
        for d, uri in zip(vf.drones, vf.uris, strict=True):
            print(f"{d.name} {uri}")
        if vf.truth_port is not None:
            print(f"truth udp://{args.host}:{vf.truth_port}")
        print("ready", flush=True)
        stop.wait(args.duration)
    finally:
        vf.stop()
        for s, h in old.items():
            signal.signal(s, h)
    rx, tx = sum(d.rx for d in vf.drones), sum(d.tx for d in vf.drones)
    print(f"vcf: stopped after {time.monotonic() - vf._t0:.1f} s; {rx} packets in, {tx} out", file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    """Add `cfflock vcf` to the CLI's subparsers."""
    v = sub.add_parser("vcf", help="run virtual Crazyflies that real cflib connects to over udp://")
    v.add_argument("--count", type=int, help="number of drones (default: the mission's, else 9)")
    v.add_argument("--base-port", type=int,
                   help="drone i listens on base+i (default: the mission's udp:// ports, else 19850)")
    v.add_argument("--host", default="127.0.0.1", help="bind address (loopback unless --allow-remote)")
    v.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --host")
    v.add_argument("--mission", help="spawn at this mission's initial positions with its sim settings")
    v.add_argument("--llc", choices=sorted(LLC_MODELS), help="LLC model (default: the mission's, else A)")
    v.add_argument("--seed", type=int, help="simulation seed (default: the mission's, else 0)")
    v.add_argument("--noise", choices=["lps", "none"], help="estimate error (default: the mission's, else lps)")
    v.add_argument("--fault", action="append", metavar="SPEC",
                   help="kind@t[:drone][:key=value,...]: close, silent, delay (magnitude s), drop (rate); "
                        "e.g. close@10:cf03, silent@5:cf01:duration=3")
    v.add_argument("--duration", type=float, help="exit after this many seconds (default: until SIGINT/SIGTERM)")
    v.add_argument("--link-timeout", type=float, default=LINK_TIMEOUT_S,
                   help="reset a drone's log blocks after this long without packets (firmware: 1 s; 0 = never)")
    v.add_argument("--quiet", action="store_true", help="do not print faults and mode changes on stderr")
    v.set_defaults(func=cmd_vcf)
