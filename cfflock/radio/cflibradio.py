"""The real radio: a `Radio` over cflib (Crazyradio, USB or the virtual fleet's udp:// links).

Why it looks the way it does (cflib-notes §3, §4, §7, §10):

* cflib runs every user callback on one thread per drone and never times out, so callbacks here only append
  to a deque and flip flags; `open()` keeps its own deadline; a freshness watchdog marks a link LOST when no
  log packet arrived for `SILENT_AFTER_S` (a silent UDP peer is never detected by cflib itself).
* Over radio any send can stall up to 2 s on the dongle's one-slot out-queue, so every command goes through a
  per-drone sender thread (`cfflock.radio.sender`). Order per drone is kept (notify-setpoint-stop then land
  stay back to back); an unsent position set-point is replaced by a newer one instead of queueing behind it.
* One log block per drone (position, yaw, battery, supervisor bits, power state: 23 of 26 bytes) at the
  mission's rate, plus a slower block with the Kalman position variance (kalman.varX/Y/Z) and the running
  loco.mode; both created once per connection (`cfflock.radio.cflib_link`, with the link's state machine).
* A LOST link is reopened from `poll()` (`cfflock.radio.reconnect`): cflib never does, and the firmware drops
  its log blocks 1 s after the last packet, so the new connection creates them again.
* With a cold TOC cache one link connects first and writes the cache; the others follow in parallel and read
  it, instead of nine links downloading the same TOCs and writing the same file at once.
* `close()` ends in cflib's `close_link()`, which sends a zero-thrust set-point: it cuts the motors. The loop
  only calls it with every drone on the ground.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cfflock.radio.base import Estimate, EstimateBatch, LinkInfo, LinkState, RadioUnavailable
from cfflock.radio.cflib_link import (
    Link,
    check_radio_present,
    default_cache_dir,
    init_drivers,
    link_stats,
    period_ms,
    setup_logs,
)
from cfflock.radio.reconnect import SILENT_AFTER_S, Reconnector, abandon, watch
from cfflock.radio.sender import Job, Sender
from cfflock.vocab import VAR_RATE_HZ

if TYPE_CHECKING:
    from cfflock.clock import Clock
    from cfflock.mission import Mission
    from cfflock.radio.preflight import PreflightReport

#: The variance block runs at most VAR_RATE_HZ (cfflock.vocab): it is for the preflight convergence check
#: and outlier rejection, not for control, and every block costs one radio packet per period.


class CflibRadio:
    """Implements `cfflock.radio.base.Radio` with cflib; every call returns at once (except `close`)."""

    def __init__(self, mission: Mission, clock: Clock, *, cache_dir: str | os.PathLike | None = None,
                 trace: bool = False) -> None:
        self.mission = mission
        self.clock = clock
        self.n = mission.n
        cfg = mission.spec.radio
        self.log_period_ms = period_ms(min(cfg.log_rate_hz, 100.0))
        self.var_period_ms = max(self.log_period_ms, period_ms(VAR_RATE_HZ))
        self.cache_dir = Path(cache_dir or cfg.cache_dir or default_cache_dir()).expanduser()
        self.trace: deque | None = deque(maxlen=200_000) if trace else None
        self._links = [Link(i, d.id, d.uri) for i, d in enumerate(mission.drones)]
        self._rx: deque[tuple[int, float, int, dict[str, float]]] = deque()
        self._closed = False
        self._reconnect = Reconnector(self._reopen)
        init_drivers()
        check_radio_present(self._links)

    # ------------------------------------------------------------------ cflib callbacks (cflib threads)
    def _wire(self, lk: Link) -> None:
        """A new Crazyflie for the link; its callbacks act only while it is the link's current one."""
        from cflib.crazyflie import Crazyflie

        cf = Crazyflie(rw_cache=str(self.cache_dir))
        lk.cf = cf
        cf.connected.add_callback(lambda uri: lk.cf is cf and self._on_connected(lk, cf))
        cf.fully_connected.add_callback(lambda uri: lk.cf is cf and lk.on_fully())
        cf.connection_failed.add_callback(lambda uri, msg: lk.cf is cf and lk.on_failed(msg))
        cf.connection_lost.add_callback(lambda uri, msg: lk.cf is cf and lk.on_lost(msg))
        cf.disconnected.add_callback(lambda uri: lk.cf is cf and lk.on_disconnected())

    def _on_connected(self, lk: Link, cf: Any) -> None:
        from cflib.crtp.crtpstack import CRTPPort

        lk.t_connected = time.monotonic()
        cf.add_port_callback(CRTPPort.SETPOINT_HL, lambda pk: lk.cf is cf and self._on_hl_reply(lk, pk))
        lk.connected = True
        lk.protocol = int(cf.platform.get_protocol_version())
        if lk.sender is not None:  # the log blocks are created off cflib's thread
            lk.sender.put(Job("cmd", lambda: setup_logs(lk, self.log_period_ms, self.var_period_ms, self._on_log,
                                                        self._on_var)))

    def _on_hl_reply(self, lk: Link, pk: Any) -> None:
        data = bytes(pk.data)
        if len(data) >= 4:
            lk.hl_reply = (data[0], data[3], self.clock.now())

    def _on_log(self, i: int, ts: int, data: dict[str, float]) -> None:
        t = self.clock.now()
        self._links[i].last_rx = t
        self._rx.append((i, t, ts, data))

    def _on_var(self, i: int, data: dict[str, float]) -> None:
        lk = self._links[i]
        lk.var = (data["kalman.varX"], data["kalman.varY"], data["kalman.varZ"])  # position variance (m²)
        mode = data.get("loco.mode")
        if mode is not None:
            lk.loco_mode = int(mode)
        lk.t_var = self.clock.now()

    # ------------------------------------------------------------------ Radio interface
    def open(self, deadline_s: float) -> dict[int, LinkInfo]:
        """Open every link in parallel; whatever is not UP after `deadline_s` is FAILED and closed.

        With a cold TOC cache (no cache file yet) the first link opens alone until its TOCs are in (at most
        half the deadline), so the others read the cache it wrote instead of all writing it at once."""
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        t_end = self.clock.now() + deadline_s
        todo = [lk for lk in self._links if lk.state not in (LinkState.UP, LinkState.CONNECTING)]
        if todo and not any(self.cache_dir.glob("*.json")):
            first = todo.pop(0)
            self._start(first)
            t_first = self.clock.now() + deadline_s / 2
            while not first.connected and first.state is LinkState.CONNECTING and self.clock.now() < t_first:
                time.sleep(0.005)
        for lk in todo:
            self._start(lk)
        while True:
            now = self.clock.now()
            pending = False
            for lk in self._links:
                if lk.state is not LinkState.CONNECTING:
                    continue
                if lk.log_error:
                    lk.fail(lk.log_error)
                    continue
                if lk.fully and lk.blocks and lk.blocks[0].started:
                    with lk.lock:
                        if lk.state is LinkState.CONNECTING:
                            lk.state, lk.last_rx = LinkState.UP, now
                else:
                    pending = True
            if not pending or now >= t_end:
                break
            time.sleep(0.005)
        for lk in self._links:
            if lk.state is LinkState.CONNECTING:
                stage = ("no answer" if not lk.connected else "TOCs loaded but parameter values incomplete"
                         if not lk.fully else "log block not started")
                lk.fail(f"not up within {deadline_s:g} s ({stage})")
        no_dongle = [lk for lk in self._links if lk.state is LinkState.FAILED and "Crazyradio" in lk.detail
                     and "not found" in lk.detail]
        if no_dongle and len(no_dongle) == self.n:
            raise RadioUnavailable(f"no usable Crazyradio: {no_dongle[0].detail}")
        return {i: self.link(i) for i in range(self.n)}

    def _start(self, lk: Link) -> None:
        lk.reset()
        self._wire(lk)
        lk.sender = Sender(lk.id, self.clock, self.trace)
        threading.Thread(target=self._open_one, args=(lk, lk.cf), name=f"cfflock-open-{lk.id}", daemon=True).start()

    def _open_one(self, lk: Link, cf: Any) -> None:
        lk.t_open = time.monotonic()
        try:
            cf.open_link(lk.uri)  # non-blocking in cflib, but a radio send can stall: keep it off the caller
        except Exception as exc:  # noqa: BLE001
            if lk.cf is cf:
                lk.on_failed(f"{type(exc).__name__}: {exc}")

    def _reopen(self, lk: Link) -> None:
        """One reconnect attempt (called from poll): abandon the lost Crazyflie and its sender thread (which
        cflib may have deadlocked, cfflock.radio.reconnect), open a new one with a new sender."""
        old, old_sender = lk.cf, lk.sender
        lk.begin_reconnect()
        self._wire(lk)
        lk.sender = Sender(lk.id, self.clock, self.trace)
        if old_sender is not None:
            old_sender.stop(0.0)
        threading.Thread(target=abandon, args=(old,), name=f"cfflock-abandon-{lk.id}", daemon=True).start()
        threading.Thread(target=self._open_one, args=(lk, lk.cf), name=f"cfflock-reopen-{lk.id}",
                         daemon=True).start()

    def poll(self) -> list[Estimate]:
        """Drain what the log callbacks delivered, in arrival order; also runs the freshness watchdog."""
        out = []
        rx = self._rx
        links = self._links
        while rx:
            i, t, ts, d = rx.popleft()
            lk = links[i]
            if lk.ts_last >= 0 and ts < lk.ts_last - (1 << 23):  # 24-bit ms counter wrapped (every ~4.66 h)
                lk.ts_wrap += 1 << 24
            lk.ts_last = ts
            if lk.var is not None and (lk.var_arr is None or lk.var_arr_src is not lk.var):
                lk.var_arr, lk.var_arr_src = np.array(lk.var, float), lk.var
            ps = d.get("pm.state")
            if ps is not None:
                lk.pm_state = int(ps)
            out.append(Estimate(
                drone=i, t_recv=t, t_drone=(ts + lk.ts_wrap) / 1000.0,
                pos=np.array((d["stateEstimate.x"], d["stateEstimate.y"], d["stateEstimate.z"]), float),
                yaw_deg=float(d.get("stateEstimate.yaw", 0.0)), vbat=float(d.get("pm.vbat", np.nan)),
                supervisor=int(d.get("supervisor.info", 0)), var=lk.var_arr,
            ))
        self._watchdog()
        return out

    def poll_batch(self) -> EstimateBatch:
        return EstimateBatch.of(self.poll())

    def _watchdog(self) -> None:
        now = self.clock.now()
        watch(self._links, now, time.monotonic())
        if not self._closed:
            self._reconnect.tick(self._links, now)

    def link(self, i: int) -> LinkInfo:
        lk = self._links[i]
        if lk.state is LinkState.UP and self.clock.now() - lk.last_rx > SILENT_AFTER_S:
            self._watchdog()
        if lk.state is LinkState.LOST and lk.silent:
            return LinkInfo(LinkState.LOST, f"{lk.id} {lk.uri}: silent (no data for "
                                            f"{self.clock.now() - lk.last_rx:.1f} s)")
        return LinkInfo(lk.state, lk.detail)

    # ------------------------------------------------------------------ commands
    def _can_send(self, lk: Link) -> bool:
        """UP, or LOST by silence only: packets may still get through, so the HL handover is still tried."""
        return lk.sender is not None and (lk.state is LinkState.UP or (lk.state is LinkState.LOST and lk.silent))

    def _cmd(self, i: int, fn: Callable[[Any], None], kind: str = "cmd") -> None:
        lk = self._links[i]
        if self._can_send(lk):
            cf = lk.cf
            lk.sender.put(Job(kind, lambda: fn(cf)))

    def send_position(self, i: int, xyz: np.ndarray, yaw_deg: float = 0.0) -> None:
        lk = self._links[i]
        if not self._can_send(lk):
            return
        x, y, z = (float(v) for v in xyz)
        yaw = float(yaw_deg)
        cf = lk.cf
        job = Job("sp", lambda: cf.commander.send_position_setpoint(x, y, z, yaw), seq=lk.sp_seq)
        lk.sp_seq += 1
        lk.sender.put(job)

    def send_positions(self, idx: np.ndarray, xyz: np.ndarray) -> None:
        for k, i in enumerate(idx):
            self.send_position(int(i), xyz[k], 0.0)

    def takeoff(self, i: int, height: float, duration_s: float) -> None:
        """Notify-setpoint-stop, then the HL take-off, back to back in one job.

        The streaming priority lasts (commander.c, firmware >= 2023.06): after any streamed set-point -
        cflib's close_link() sends one, so a previous session or a no-go preflight leaves it - the
        firmware plans an HL take-off but ignores its set-points. Relaxing the priority first makes the
        take-off fly; on a drone that holds no streaming priority the notify changes nothing."""
        h, d = float(height), float(duration_s)

        def run(cf: Any) -> None:
            cf.commander.send_notify_setpoint_stop()
            cf.high_level_commander.takeoff(h, d, yaw=0.0)  # yaw in radians

        self._cmd(i, run)

    def land(self, i: int, height: float, duration_s: float) -> None:
        h, d = float(height), float(duration_s)
        self._cmd(i, lambda cf: cf.high_level_commander.land(h, d, yaw=None))  # keep the current yaw

    def go_to(self, i: int, xyz: np.ndarray, duration_s: float) -> None:
        x, y, z = (float(v) for v in xyz)
        d = float(duration_s)
        # absolute, yaw in radians; a newer move supersedes an unsent one (the flock's go_to every tick)
        self._cmd(i, lambda cf: cf.high_level_commander.go_to(x, y, z, 0.0, d), kind="mv")

    def notify_setpoint_stop(self, i: int) -> None:
        self._cmd(i, lambda cf: cf.commander.send_notify_setpoint_stop())

    def emergency_stop(self, i: int) -> None:
        """Latched motor cut (reboot needed); jumps the drone's queue."""
        lk = self._links[i]
        if not self._can_send(lk):
            return
        cf, proto = lk.cf, lk.protocol
        if proto >= 12:
            lk.sender.urgent(Job("cmd", lambda: cf.supervisor.send_emergency_stop()))
        else:  # firmware before 2026.04 only has the legacy localization channel
            lk.sender.urgent(Job("cmd", lambda: cf.loc.send_emergency_stop()))

    def arm(self, i: int) -> None:
        """supervisor.send_arming_request(True) (cflib falls back to the platform port below protocol 12)."""
        self._cmd(i, lambda cf: cf.supervisor.send_arming_request(True))

    def keepalive(self, i: int) -> None:
        lk = self._links[i]
        if lk.protocol >= 12:
            self._cmd(i, lambda cf: cf.supervisor.send_emergency_stop_watchdog(), kind="ka")
        else:
            self._cmd(i, lambda cf: cf.loc.send_emergency_stop_watchdog(), kind="ka")

    # ------------------------------------------------------------------ preflight support
    def set_param(self, i: int, name: str, value: float | int) -> None:
        """Queue a parameter write (cflib's param updater sends it and waits for the echo)."""
        self._cmd(i, lambda cf: cf.param.set_value(name, value))

    def param(self, i: int, name: str) -> str | None:
        """A parameter value from cflib's cache (complete after `fully_connected`); None if not in the TOC."""
        lk = self._links[i]
        if lk.cf is None or not lk.fully:
            return None
        group, _, leaf = name.partition(".")
        try:
            return str(lk.cf.param.values[group][leaf])
        except KeyError:
            return None

    def reset_estimator(self, i: int) -> None:
        """kalman.resetEstimation 1 -> 0 with cflib's 0.1 s gap, on the drone's sender thread."""
        def run(cf: Any) -> None:
            cf.param.set_value("kalman.resetEstimation", "1")
            time.sleep(0.1)
            cf.param.set_value("kalman.resetEstimation", "0")

        self._cmd(i, run)

    def has_variance(self, i: int) -> bool:
        return self._links[i].has_var

    def hl_reply(self, i: int) -> tuple[int, int, float] | None:
        """(command, result, clock time) of the last HL commander answer: 0 ok, 1 refused, 16 EBUSY."""
        return self._links[i].hl_reply

    def loco_mode(self, i: int) -> int | None:
        """The Loco deck's running mode as last logged (None before the first sample or without the variable)."""
        return self._links[i].loco_mode

    def pm_state(self, i: int) -> int | None:
        return self._links[i].pm_state

    def preflight_report(self, timeout: float | None = None) -> PreflightReport:
        """The full go/no-go (cfflock.radio.preflight) on this radio; blocks for at most `timeout` s."""
        from cfflock.radio.preflight import preflight

        if timeout is None:
            timeout = self.mission.spec.radio.estimator_timeout_s + 2.0
        return preflight(self, self.mission, self.clock, timeout)

    # ------------------------------------------------------------------ diagnostics, close, truth
    def stats(self) -> dict[str, Any]:
        """Per-drone send counters and connection times (benchmarks, post-flight diagnostics)."""
        return {lk.id: link_stats(lk) for lk in self._links}

    def close(self) -> None:
        """Flush each drone's queued commands, then close its link. Motors stop: call only on the ground."""
        if self._closed:
            return
        self._closed = True
        threads = []
        for lk in self._links:
            with lk.lock:
                lk.closing = True
                was = lk.state
                if was is not LinkState.FAILED:
                    lk.state = LinkState.CLOSED
            if lk.cf is not None and was is not LinkState.FAILED:
                threads.append(lk.close_async())
        t_end = time.monotonic() + 4.0
        for th in threads:
            th.join(max(0.0, t_end - time.monotonic()))

    def truth(self) -> np.ndarray | None:
        return None

