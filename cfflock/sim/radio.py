"""The in-process mock radio: a `Radio` over a `SimFleet`, with latency, jitter, loss and faults.

It has no thread. Every call first advances the simulated fleet to the clock's present, processing the
events in between (set-points reaching the drones, log packets leaving them) in time order, so the same
code serves wall-clock dry runs and simulated-time runs, and a seeded simulated run is bit-identical.
A ground station that stops calling it is still punished: the next call integrates the gap, and the
firmware rules (level-out, motor cut, lock) apply inside it.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from cfflock.clock import Clock
from cfflock.radio.base import Estimate, EstimateBatch, LinkInfo, LinkState
from cfflock.sim.fleet import SimFleet
from cfflock.sim.llc import LLC_MODELS, LLCModel
from cfflock.sim.noise import LpsNoise

if TYPE_CHECKING:
    from cfflock.mission import Mission
    from cfflock.sim.faults import FaultInjector


def build_fleet(mission: Mission, rng: np.random.Generator, llc: LLCModel | None = None) -> SimFleet:
    """The simulated drones of a mission, on the ground at their spawn points.

    `llc` replaces the mission's `sim.llc` table entry (the bench's "what if the LLC overshot more"); the
    mission's `sim.accel_noise` still applies on top. The sensor gets its own generator (spawned from
    `rng`), so the noise mode never changes the LLC's process-noise draws and paper-vs-lps comparisons stay
    paired per seed."""
    sim = mission.spec.sim
    llc = LLC_MODELS[sim.llc] if llc is None else llc
    if sim.accel_noise is not None:
        from dataclasses import replace

        llc = replace(llc, accel_noise=sim.accel_noise)
    starts = np.array([d.spawn for d in mission.drones], float)
    fleet = SimFleet(starts, llc, rng, dt=sim.dt)
    noise = sim.noise
    if noise.mode == "lps" and noise.sigma > 0:
        fleet.sensor = LpsNoise(
            mission.n, sigma=noise.sigma, sigma_z=noise.sigma * 1.2, tau=noise.tau,
            outlier_rate=noise.outlier_rate, bias=noise.bias, rng=rng.spawn(1)[0],
        )
    return fleet


class MockRadio:
    """Implements `cfflock.radio.base.Radio` over simulated drones."""

    def __init__(self, mission: Mission, clock: Clock, seed: int | None = None,
                 faults: FaultInjector | None = None, llc: LLCModel | None = None) -> None:
        seq = np.random.SeedSequence(mission.seed if seed is None else seed)
        fleet_ss, link_ss = seq.spawn(2)
        self.mission = mission
        self.clock = clock
        self.fleet = build_fleet(mission, np.random.default_rng(fleet_ss), llc)
        self.n = mission.n
        self._rng = np.random.default_rng(link_ss)
        lat = mission.spec.sim.latency
        self._obs_lat, self._sp_lat, self._jitter = lat.observation_s, lat.setpoint_s, lat.jitter_s
        self._loss = mission.spec.sim.loss
        self._log_period = 1.0 / mission.spec.radio.log_rate_hz
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._inbox: list[tuple[float, int, Estimate]] = []
        self._last_cmd_t = np.full(self.n, -np.inf)
        self._last_obs_t = np.full(self.n, -np.inf)
        self._links = [LinkInfo(LinkState.CLOSED)] * self.n
        self._up_key: tuple[LinkInfo, ...] = ()
        self._up = np.zeros(self.n, bool)
        self._all_up = False
        self._next_log = 0.0
        self.faults = faults
        self.sent = {"position": 0, "hl": 0, "keepalive": 0, "lost": 0}

    # ------------------------------------------------------------------ simulation plumbing
    def _advance(self) -> None:
        now = self.clock.now()
        while True:
            t_ev = self._events[0][0] if self._events else np.inf
            t_next = min(t_ev, self._next_log)
            if t_next > now:
                break
            self.fleet.advance_to(t_next)
            if t_ev <= self._next_log:
                _, _, fn = heapq.heappop(self._events)
                fn()
            else:
                self._sample_logs(self._next_log)
                self._next_log += self._log_period
        self.fleet.advance_to(now)

    def _sample_logs(self, t: float) -> None:
        fleet, n = self.fleet, self.n
        est = fleet.estimates()
        vb, sp = fleet.telemetry()
        if self.faults is None and not self._loss and not self._jitter:
            # the common case: every packet of this sample arrives at once, as one batch (no draws are skipped:
            # without loss and jitter the slow path below draws nothing either)
            up = self._up_mask()
            t_recv = t + self._obs_lat
            if self._all_up:
                if self._last_obs_t.max() <= t_recv:
                    self._last_obs_t[:] = t_recv
                    b = EstimateBatch(np.arange(n), np.full(n, t_recv), np.full(n, t), est, vb, sp)
                    heapq.heappush(self._inbox, (t_recv, next(self._seq), b))
                    return
            else:
                idx = np.flatnonzero(up)
                if len(idx) and self._last_obs_t[idx].max() <= t_recv:
                    self._last_obs_t[idx] = t_recv
                    m = len(idx)
                    b = EstimateBatch(idx, np.full(m, t_recv), np.full(m, t), est[idx], vb[idx], sp[idx])
                    heapq.heappush(self._inbox, (t_recv, next(self._seq), b))
                    return
        lost = (self._rng.random(n) < self._loss).tolist() if self._loss else None
        delay = self._obs_lat + self._rng.uniform(0.0, self._jitter, n) if self._jitter else np.full(n, self._obs_lat)
        t_recv_all = np.maximum(t + delay, self._last_obs_t)  # a link delivers in order
        up = LinkState.UP
        vbat, sup = vb.tolist(), sp.tolist()
        for i in range(n):
            if self._links[i].state is not up:
                continue
            pos = est[i]
            t_recv = t_recv_all[i]
            if self.faults is not None:
                pos, extra, drop = self.faults.on_estimate(i, t, pos)
                if drop:
                    continue
                if extra:  # the spike delays this packet; it must not accumulate over the packets behind it
                    t_recv = max(t + delay[i] + extra, self._last_obs_t[i])
            if lost is not None and lost[i]:
                self.sent["lost"] += 1
                continue
            self._last_obs_t[i] = t_recv
            e = Estimate(i, float(t_recv), t, pos, 0.0, vbat[i], sup[i])
            heapq.heappush(self._inbox, (t_recv, next(self._seq), e))

    def _up_mask(self) -> np.ndarray:
        key = tuple(self._links)
        if key != self._up_key:  # links change a few times per flight
            self._up_key = key
            self._up = np.array([ln.state is LinkState.UP for ln in key], bool)
            self._all_up = bool(self._up.all())
        return self._up

    def _schedule(self, i: int, fn: Callable[[], None], lossy: bool = False) -> None:
        if self._links[i].state is not LinkState.UP:
            return
        now = self.clock.now()
        extra = 0.0
        if self.faults is not None:
            extra, drop = self.faults.on_command(i, now)
            if drop:
                return
        if lossy and self._rng.random() < self._loss:
            self.sent["lost"] += 1
            return
        jitter = self._rng.uniform(0.0, self._jitter) if self._jitter else 0.0
        t = max(now + self._sp_lat + jitter + extra, self._last_cmd_t[i])  # commands arrive in send order
        self._last_cmd_t[i] = t
        heapq.heappush(self._events, (t, next(self._seq), fn))

    # ------------------------------------------------------------------ Radio interface
    def open(self, deadline_s: float) -> dict[int, LinkInfo]:
        for i in range(self.n):
            dead = self.faults is not None and self.faults.link_dead(i, self.clock.now())
            self._links[i] = LinkInfo(LinkState.FAILED, "mock link refused") if dead else LinkInfo(LinkState.UP)
        self._next_log = self.clock.now()
        return dict(enumerate(self._links))

    def _drain(self) -> list[Estimate | EstimateBatch]:
        self._advance()
        if self.faults is not None:
            self.faults.update_links(self, self.clock.now())
        now = self.clock.now()
        out = []
        while self._inbox and self._inbox[0][0] <= now:
            out.append(heapq.heappop(self._inbox)[2])
        return out

    def poll(self) -> list[Estimate]:
        out: list[Estimate] = []
        for item in self._drain():
            out.extend(item.estimates() if isinstance(item, EstimateBatch) else [item])
        return out

    def poll_batch(self) -> EstimateBatch:
        items = self._drain()
        if len(items) == 1 and isinstance(items[0], EstimateBatch):
            return items[0]
        batches: list[EstimateBatch] = []
        run: list[Estimate] = []  # consecutive single packets, batched together in arrival order
        for item in items:
            if isinstance(item, EstimateBatch):
                if run:
                    batches.append(EstimateBatch.of(run))
                    run = []
                batches.append(item)
            else:
                run.append(item)
        if run:
            batches.append(EstimateBatch.of(run))
        return EstimateBatch.concat(batches)

    def send_position(self, i: int, xyz: np.ndarray, yaw_deg: float = 0.0) -> None:
        self.sent["position"] += 1
        p = np.array(xyz, float)
        self._schedule(i, lambda: self.fleet.position_setpoint(i, p, yaw_deg), lossy=True)

    def send_positions(self, idx: np.ndarray, xyz: np.ndarray) -> None:
        """With no jitter, loss or faults every set-point of a tick arrives together: one event, not n."""
        idx = np.asarray(idx, dtype=np.intp)
        if self._jitter or self._loss or self.faults is not None or not len(idx):
            for k, i in enumerate(idx):
                self.send_position(int(i), xyz[k], 0.0)
            return
        up = self._up_mask()[idx]
        idx, sp = idx[up], np.array(xyz, float)[up]
        if not len(idx):
            return
        self.sent["position"] += len(idx)
        t = max(self.clock.now() + self._sp_lat, float(self._last_cmd_t[idx].max()))
        self._last_cmd_t[idx] = t
        heapq.heappush(self._events, (t, next(self._seq), lambda: self.fleet.position_setpoints(idx, sp)))

    def takeoff(self, i: int, height: float, duration_s: float) -> None:
        self.sent["hl"] += 1
        self._schedule(i, lambda: self.fleet.hl_takeoff(i, height, duration_s))

    def land(self, i: int, height: float, duration_s: float) -> None:
        self.sent["hl"] += 1
        self._schedule(i, lambda: self.fleet.hl_land(i, height, duration_s))

    def go_to(self, i: int, xyz: np.ndarray, duration_s: float) -> None:
        self.sent["hl"] += 1
        p = np.array(xyz, float)
        self._schedule(i, lambda: self.fleet.hl_goto(i, p, duration_s))

    def notify_setpoint_stop(self, i: int) -> None:
        self._schedule(i, lambda: self.fleet.notify_setpoint_stop(i))

    def emergency_stop(self, i: int) -> None:
        self._schedule(i, lambda: self.fleet.emergency_stop(i))

    def keepalive(self, i: int) -> None:
        self.sent["keepalive"] += 1
        self._schedule(i, lambda: self.fleet.estop_watchdog(i), lossy=True)

    def link(self, i: int) -> LinkInfo:
        return self._links[i]

    def set_link(self, i: int, info: LinkInfo) -> None:
        """Fault injection: a link dies (LOST) or comes back (UP)."""
        self._links[i] = info

    def close(self) -> None:
        self._advance()
        for i in range(self.n):
            if self._links[i].state is LinkState.UP:
                self.fleet.stop_setpoint(i)  # cflib's close_link() sends zero thrust: motors off
            self._links[i] = LinkInfo(LinkState.CLOSED)

    def truth(self) -> np.ndarray | None:
        self._advance()
        return self.fleet.pos.copy()
