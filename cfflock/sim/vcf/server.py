"""Virtual Crazyflies that real cflib flies over ``udp://`` (docs/vcf.md): the sockets and the threads.

Why: the cflib adapter and the whole ground station must be exercised through real cflib, without
hardware and without a mock of cflib. Each virtual drone is one UDP socket speaking CRTP exactly as
cflib >= 0.1.32's UDP driver expects (one packet per datagram, replies from the bound socket). What a
packet does is `firmware` (one handler per CRTP port); the physics and the firmware's safety rules are
the in-process mock's `SimFleet`. This module moves datagrams, injects faults at the link and answers
the truth/control socket.

Threads: ``vcf-sim`` advances the fleet at ``sim_rate_hz``; ``vcf-io`` runs one selector over every
drone socket and the truth socket, answers requests, emits log data at each block's period and runs
fault timers. Both take the firmware's lock around the fleet. Run it in its own process
(`client.spawn_fleet`): in the client's process the GIL halves the delivered log rate.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import json
import math
import selectors
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cfflock.sim.fleet import DroneMode, SimFleet
from cfflock.sim.vcf.control import TruthRecord, answer, truth
from cfflock.sim.vcf.crtp import PLATFORMS
from cfflock.sim.vcf.defaults import DEFAULT_BASE_PORT, DEFAULT_HOST, default_fleet, is_loopback
from cfflock.sim.vcf.drone import DroneFirmware
from cfflock.sim.vcf.firmware import Firmware
from cfflock.sim.vcf.linkfaults import LINK_DROP, FaultWindow, LinkFaults
from cfflock.sim.vcf.logblocks import LINK_TIMEOUT_S


@dataclass(kw_only=True)
class _Drone(DroneFirmware):
    """A drone's firmware state plus its end of the link."""

    port: int
    sock: socket.socket | None = None
    client: tuple[str, int] | None = None
    rx: int = 0
    tx: int = 0


class VirtualFleet:
    """N virtual Crazyflies on ports ``base_port + i``; see the module docstring.

    ``truth_port`` (default ``base_port - 1``, None = off) answers ``b"TRUTH?"`` with the ground truth as
    JSON and JSON control requests (``{"op": "inject"|"reboot"|"truth", ...}``) for tests in another process.
    """

    def __init__(
        self,
        count: int,
        base_port: int = DEFAULT_BASE_PORT,
        host: str = DEFAULT_HOST,
        fleet: SimFleet | None = None,
        *,
        names: Sequence[str] | None = None,
        truth_port: int | None | str = "auto",
        allow_remote: bool = False,
        sim_rate_hz: float = 200.0,
        link_timeout_s: float | None = LINK_TIMEOUT_S,
        seed: int = 0,
        verbose: bool = False,
        platform: str = "cf21",
        truth_log: str | None = None,
    ) -> None:
        if count < 1:
            raise ValueError("count must be >= 1")
        if not allow_remote and not is_loopback(host):
            raise ValueError(f"host {host!r} is not a loopback address (pass allow_remote=True to serve it)")
        if platform not in PLATFORMS:
            raise ValueError(f"unknown platform {platform!r}; expected one of {', '.join(PLATFORMS)}")
        self.fleet = fleet if fleet is not None else default_fleet(count, seed=seed)
        if self.fleet.n != count:
            raise ValueError(f"fleet has {self.fleet.n} drones, count is {count}")
        if PLATFORMS[platform][1]:
            self.fleet.require_arming()
        self.platform = platform
        self.firmware = Firmware(self.fleet, link_timeout_s, platform)
        self.count, self.base_port, self.host = count, int(base_port), host
        self.truth_port = self.base_port - 1 if truth_port == "auto" else truth_port
        names = list(names) if names is not None else [f"cf{i + 1:02d}" for i in range(count)]
        self.drones = [_Drone(i, names[i], port=self.base_port + i) for i in range(count)]
        self.verbose = verbose  # print events (faults, mode changes) on stderr
        self.sim_rate_hz = float(sim_rate_hz)
        self.faults = LinkFaults(count, seed)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._sel: selectors.BaseSelector | None = None
        self._truth_sock: socket.socket | None = None
        self._delayed: list[tuple[float, int, _Drone, bytes]] = []
        self._actions: list[tuple[float, int, Callable[[], None]]] = []  # (monotonic, seq, fn): fault timers
        self._pending: list[tuple[float, int, Callable[[], None]]] = []  # from other threads, moved in by io
        self._seq = itertools.count()
        self.events: deque[str] = deque(maxlen=1000)  # faults and mode changes, also printed on stderr
        self.record = TruthRecord(truth_log)  # the closest airborne pair (and a truth log), every sim step
        self._modes = self.fleet.mode.copy()

    # ------------------------------------------------------------------ lifecycle
    @property
    def uris(self) -> list[str]:
        return [f"udp://{self.host}:{d.port}" for d in self.drones]

    def uptime(self) -> float:
        """Seconds since start() (since construction before it)."""
        return time.monotonic() - self.firmware.t0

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
        now = time.monotonic()
        self.firmware.boot(now)
        for d in self.drones:
            d.boot(now)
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
        self.record.close()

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
        """Take the drone's radio off: its log blocks live on until the firmware's link-loss rule drops them
        (a dropout shorter than LINK_TIMEOUT_S keeps them, as on a Crazyflie)."""
        if d.sock is not None:
            if self._sel is not None:
                try:
                    self._sel.unregister(d.sock)
                except (KeyError, ValueError):
                    pass
            d.sock.close()
            d.sock = None
        d.client = None

    def _close_all(self) -> None:
        for d in self.drones:
            self._close(d)
            d.blocks.clear()
        if self._truth_sock is not None:
            self._truth_sock.close()
            self._truth_sock = None
        if self._sel is not None:
            self._sel.close()
            self._sel = None

    # ------------------------------------------------------------------ simulation thread
    def _sim_loop(self) -> None:
        period = 1.0 / self.sim_rate_hz
        fw = self.firmware
        nxt = time.monotonic()
        while not self._stop.wait(max(0.0, nxt - time.monotonic())):
            now = time.monotonic()
            with fw.lock:
                fw.advance(now)
                self.record.observe(self.fleet)
                changed = np.flatnonzero(self.fleet.mode != self._modes)
                if changed.size:
                    moves = [(int(i), DroneMode(int(self._modes[i])).name, DroneMode(int(self.fleet.mode[i])).name)
                             for i in changed]
                    self._modes = self.fleet.mode.copy()
            if changed.size:
                for i, a, b in moves:
                    self._note(f"{self.drones[i].name} {a} -> {b}")
            for d in fw.tick(self.drones, now):  # type: ignore[arg-type]
                self._schedule(now, lambda d=d: self._power_off(d))
            nxt += period
            if nxt < now - 0.1:  # fell far behind (suspended): do not spin to catch up
                nxt = now + period

    def handle(self, d: DroneFirmware, data: bytes, now: float) -> list[bytes]:
        """Replies (whole datagrams) to one datagram from the client: `Firmware.handle`."""
        return self.firmware.handle(d, data, now)

    # ------------------------------------------------------------------ faults and control
    def inject(self, drone: int | str | None, kind: str, *, duration: float | None = None, magnitude: float = 0.0,
               rate: float = 0.0, at: float = 0.0) -> None:
        """Start fault ``kind`` on one drone (index or name; None = every drone) ``at`` s from now.

        link_drop: the socket closes (cflib sees ICMP refused → connection_lost); reopens after ``duration``.
        silent_link: bound but mute both ways (no replies, no log data; cflib notices nothing).
        latency_spike: ``magnitude`` s added to everything the drone sends.
        packet_loss: lose ``rate`` of packets both ways.
        """
        first = self.faults.window(kind, time.monotonic() + max(0.0, at), duration, magnitude, rate)
        targets = self.drones if drone is None else [self.drones[self.drone_index(drone)]]
        for d in targets:
            w = dataclasses.replace(first)
            self._schedule(w.t0, lambda d=d, w=w: self._begin(d, w))
            if w.t1 < math.inf:
                self._schedule(w.t1, lambda d=d, w=w: self._end(d, w))

    def reboot(self, drone: int | str) -> None:
        """Power cycle one drone: SimFleet.reboot (latches cleared), log blocks and params reset."""
        d = self.drones[self.drone_index(drone)]

        def do() -> None:
            self.firmware.reboot(d, time.monotonic())
            if d.sock is None and not self.faults.active(d.index, LINK_DROP):
                self._open(d)
            self._note(f"{d.name} rebooted")

        self._schedule(time.monotonic(), do)

    def _power_off(self, d: _Drone) -> None:
        """The power manager shut the drone down (pm_stm32f4.c): no radio until a reboot."""
        self._close(d)
        d.blocks.clear()
        self._note(f"{d.name} battery critically low: shut down")

    def set_positioning(self, drone: int | str, on: bool) -> None:
        """Give or take away the drone's view of the anchors (its Loco deck's ranging, its filter's updates)."""
        self.drones[self.drone_index(drone)].onboard.lps_on = bool(on)

    def set_battery_offset(self, drone: int | str, volts: float) -> None:
        """Extra sag on the drone's battery (V), e.g. to walk it into low power."""
        with self.firmware.lock:
            self.fleet.battery_offset[self.drone_index(drone)] = float(volts)

    def drone_index(self, drone: int | str) -> int:
        """The index of a drone given by name (`cf03`) or index (int or digits); ValueError if none."""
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
            with self.firmware.lock:  # the io thread moves these into _actions
                self._pending.append((t, next(self._seq), fn))
        else:
            heapq.heappush(self._actions, (t, next(self._seq), fn))

    def _note(self, msg: str) -> None:
        line = f"{self.uptime():8.3f} {msg}"
        self.events.append(line)
        if self.verbose:
            print(f"vcf: {line}", file=sys.stderr, flush=True)

    def _begin(self, d: _Drone, w: FaultWindow) -> None:
        self.faults.begin(d.index, w)
        if w.kind == LINK_DROP:
            self._close(d)
        self._note(f"{d.name} fault {w.kind} begins" + (f" ({w.value:g})" if w.value else ""))

    def _end(self, d: _Drone, w: FaultWindow) -> None:
        self.faults.end(d.index, w)
        if w.kind == LINK_DROP and d.sock is None and d.powered and not self.faults.active(d.index, LINK_DROP):
            try:
                self._open(d)
            except OSError as exc:
                self._note(f"{d.name} cannot reopen: {exc}")
        self._note(f"{d.name} fault {w.kind} ends")

    def truth(self) -> dict[str, Any]:
        """Ground truth for tests: time, positions, modes, latches, crash counts, link states (`control.truth`)."""
        return truth(self)

    def _on_control(self, data: bytes, addr: tuple[str, int]) -> None:
        reply = answer(self, data)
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
                with self.firmware.lock:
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
            if d.sock is not sock or self.faults.silent(d.index) or self.faults.lost(d.index):
                continue
            d.client, d.last_rx = addr, now
            d.rx += 1
            try:
                replies = self.firmware.handle(d, data, now)
            except (struct.error, IndexError, ValueError) as exc:
                self._note(f"{d.name} malformed packet {data.hex()}: {exc}")
                continue
            for r in replies:
                self._send(d, r, now)

    def _send(self, d: _Drone, data: bytes, now: float) -> None:
        if self.faults.silent(d.index) or self.faults.lost(d.index):
            return
        delay = self.faults.delay(d.index)
        if delay > 0:
            heapq.heappush(self._delayed, (now + delay, next(self._seq), d, data))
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
        packets, nxt = self.firmware.logs.due(d, now)
        for pkt in packets:
            self._send(d, pkt, now)
        return nxt

