"""The in-process mock radio: a `Radio` over a `SimFleet`, with latency, jitter, loss and faults.

It has no thread. Every call first advances the simulated fleet to the clock's present, processing the
events in between (set-points reaching the drones, log packets leaving them) in time order, so the same
code serves wall-clock dry runs and simulated-time runs, and a seeded simulated run is bit-identical.
A ground station that stops calling it is still punished: the next call integrates the gap, and the
firmware rules (level-out, motor cut, lock) apply inside it.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from cfflock.clock import Clock
from cfflock.radio.base import Estimate, EstimateBatch, LinkInfo, LinkState
from cfflock.sim.batches import GOTO, KEEPALIVE, OTHER, POSITION, Commands, Packets
from cfflock.sim.fleet import build_fleet
from cfflock.sim.llc import LLCModel

if TYPE_CHECKING:
    from cfflock.mission import Mission
    from cfflock.sim.faults import FaultInjector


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
        self._buf = np.empty(0)  # the link rng's doubles, drawn ahead (see `_doubles`)
        self._bufpos = 0
        lat = mission.spec.sim.latency
        self._obs_lat, self._sp_lat, self._jitter = lat.observation_s, lat.setpoint_s, lat.jitter_s
        self._loss = mission.spec.sim.loss
        self._log_period = 1.0 / mission.spec.radio.log_rate_hz
        self._events: list[tuple[float, int, Callable[[], None] | Commands]] = []
        self._seq = 0  # heap order among entries of equal time (cfflock.sim.batches)
        self._open: Commands | None = None  # the entry this tick's commands join
        self._inbox: list[tuple[float, int, Estimate | EstimateBatch | Packets]] = []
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
    def _doubles(self, k: int) -> np.ndarray:
        """The link rng's next k uniform doubles. Every link draw (loss: `random()`, jitter: `uniform(0, j)`,
        which is 0 + j·random()) takes doubles from this one stream in the order the calls were made, so
        drawing them ahead in blocks gives the draws one call at a time would, at a fraction of the cost."""
        if self._bufpos + k > len(self._buf):
            self._buf = np.concatenate([self._buf[self._bufpos:], self._rng.random(max(4096, k))])
            self._bufpos = 0
        out = self._buf[self._bufpos:self._bufpos + k]
        self._bufpos += k
        return out

    def _double(self) -> float:
        if self._bufpos >= len(self._buf):
            self._buf, self._bufpos = self._rng.random(4096), 0
        v = float(self._buf[self._bufpos])
        self._bufpos += 1
        return v

    def _next_seq(self, m: int = 1) -> int:
        """The first of `m` consecutive sequence numbers."""
        s = self._seq
        self._seq += m
        return s

    def _advance(self) -> None:
        now = self.clock.now()
        events = self._events
        while True:
            t_ev = events[0][0] if events else np.inf
            t_next = min(t_ev, self._next_log)
            if t_next > now:
                break
            self.fleet.advance_to(t_next)
            if t_ev <= self._next_log:
                _, _, fn = heapq.heappop(events)
                if isinstance(fn, Commands):
                    if fn is self._open:
                        self._open = None
                    key = fn.run(self.fleet, min(now, self._next_log), (events[0][0], events[0][1]) if events else None)
                    if key is not None:
                        heapq.heappush(events, (key[0], key[1], fn))
                else:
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
                    heapq.heappush(self._inbox, (t_recv, self._next_seq(), b))
                    return
            else:
                idx = np.flatnonzero(up)
                if len(idx) and self._last_obs_t[idx].max() <= t_recv:
                    self._last_obs_t[idx] = t_recv
                    m = len(idx)
                    b = EstimateBatch(idx, np.full(m, t_recv), np.full(m, t), est[idx], vb[idx], sp[idx])
                    heapq.heappush(self._inbox, (t_recv, self._next_seq(), b))
                    return
        lost = (self._doubles(n) < self._loss).tolist() if self._loss else None
        delay = self._obs_lat + (0.0 + self._jitter * self._doubles(n)) if self._jitter else np.full(n, self._obs_lat)
        t_recv_all = np.maximum(t + delay, self._last_obs_t)  # a link delivers in order
        if self.faults is None:  # each packet with its own arrival time, all in one entry
            keep = self._up_mask() & ~np.array(lost, bool) if lost is not None else self._up_mask().copy()
            if lost is not None:
                self.sent["lost"] += int((self._up_mask() & np.array(lost, bool)).sum())
            idx = np.flatnonzero(keep)
            if len(idx):
                self._last_obs_t[idx] = t_recv_all[idx]
                m = len(idx)
                seq = self._next_seq(m) + np.arange(m)
                self._push_packets(EstimateBatch(idx, t_recv_all[idx], np.full(m, t), est[idx], vb[idx], sp[idx]), seq)
            return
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
            heapq.heappush(self._inbox, (t_recv, self._next_seq(), e))

    def _push_packets(self, b: EstimateBatch, seq: np.ndarray) -> None:
        p = Packets(b, seq)
        heapq.heappush(self._inbox, (*p.key(), p))

    def _up_mask(self) -> np.ndarray:
        key = tuple(self._links)
        if key != self._up_key:  # links change a few times per flight
            self._up_key = key
            self._up = np.array([ln.state is LinkState.UP for ln in key], bool)
            self._all_up = bool(self._up.all())
        return self._up

    def _schedule(self, i: int, fn: Callable[[], None] | None, lossy: bool = False, kind: int = OTHER,
                  xyz: np.ndarray | None = None) -> None:
        """Queue a command to drone i (its arrival: latency, jitter, a fault's spike, in send order per link);
        `kind` POSITION (set-point `xyz`) or KEEPALIVE lets the batch apply it vectorised, else `fn` runs."""
        if self._links[i].state is not LinkState.UP:
            return
        now = self.clock.now()
        extra = 0.0
        if self.faults is not None:
            extra, drop = self.faults.on_command(i, now)
            if drop:
                return
        if lossy and self._double() < self._loss:
            self.sent["lost"] += 1
            return
        jitter = 0.0 + self._jitter * self._double() if self._jitter else 0.0
        t = max(now + self._sp_lat + jitter + extra, self._last_cmd_t[i])  # commands arrive in send order
        self._last_cmd_t[i] = t
        self._entry(now, t).add(t, self._next_seq(), kind, i, xyz, fn)

    def _entry(self, now: float, t_min: float) -> Commands:
        """The open heap entry for commands arriving no earlier than t_min (a new one if needed)."""
        b = self._open
        if b is not None and t_min >= b.t_lb:
            return b
        b = Commands(now + self._sp_lat)
        if not t_min >= b.t_lb:  # (a negative fault delay) keyed by itself, never joined
            b.t_lb = t_min
        else:
            self._open = b
        heapq.heappush(self._events, (b.t_lb, self._seq, b))
        return b

    def _send_drawn(self, idx: np.ndarray, xyz: np.ndarray | None, kind: int = POSITION) -> None:
        """`send_position` (or `keepalive`, `xyz` None) for distinct drones idx without faults, vectorised: the
        same draws in the same order (per drone: loss, then jitter if not lost), the same arrival times and
        sequence numbers."""
        self.sent["position" if kind == POSITION else "keepalive"] += len(idx)
        up = self._up_mask()[idx]
        ids = idx[up]
        sp = None if xyz is None else xyz[up]
        m = len(ids)
        if not m:
            return
        if self._loss:  # whether drone k draws a jitter depends on its loss draw: walk the stream
            if self._bufpos + 2 * m > len(self._buf):
                self._buf = np.concatenate([self._buf[self._bufpos:], self._rng.random(max(4096, 2 * m))])
                self._bufpos = 0
            v = self._buf[self._bufpos:self._bufpos + 2 * m].tolist()
            lost, u, c = np.zeros(m, bool), np.zeros(m), 0
            for k in range(m):
                lost[k] = v[c] < self._loss
                c += 1
                if not lost[k] and self._jitter:
                    u[k] = 0.0 + self._jitter * v[c]
                    c += 1
            self._bufpos += c
            self.sent["lost"] += int(lost.sum())
            ids, u = ids[~lost], u[~lost]
            sp = None if sp is None else sp[~lost]
            if not len(ids):
                return
        elif self._jitter:
            u = 0.0 + self._jitter * self._doubles(2 * m)[1::2]  # each drone: a loss draw (unused), a jitter
        else:
            self._doubles(m)
            u = np.zeros(m)
        now = self.clock.now()
        t = np.maximum(((now + self._sp_lat) + u) + 0.0, self._last_cmd_t[ids])
        self._last_cmd_t[ids] = t
        seq = self._next_seq(len(ids))
        self._entry(now, float(t.min())).add_many(t, seq, kind, ids, sp)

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
        out: list[Estimate | EstimateBatch] = []
        inbox = self._inbox
        while inbox and inbox[0][0] <= now:
            item = heapq.heappop(inbox)[2]
            if isinstance(item, Packets):
                got = item.take(now, (inbox[0][0], inbox[0][1]) if inbox else None)
                if len(got):
                    out.append(got)
                if not item.done():
                    heapq.heappush(inbox, (*item.key(), item))
            else:
                out.append(item)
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
        self._schedule(i, None, lossy=True, kind=POSITION, xyz=np.array(xyz, float))  # yaw: the fleet ignores it

    def send_positions(self, idx: np.ndarray, xyz: np.ndarray) -> None:
        """With no jitter, loss or faults every set-point of a tick arrives together: one event, not n."""
        idx = np.asarray(idx, dtype=np.intp)
        if self._jitter or self._loss or self.faults is not None or not len(idx):
            if self.faults is None and len(idx) and len(np.unique(idx)) == len(idx):
                self._send_drawn(idx, np.asarray(xyz, float).reshape(-1, 3))
                return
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
        heapq.heappush(self._events, (t, self._next_seq(), lambda: self.fleet.position_setpoints(idx, sp)))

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

    def go_tos(self, idx: np.ndarray, xyz: np.ndarray, duration_s: float) -> None:
        """`go_to(i, xyz[k], duration_s)` for every i = idx[k], in that order: the flock's moves of a tick. Distinct
        drones without faults join one batch entry with the draws one call at a time would make (a jitter
        draw per drone whose link is up, no loss draw: HL commands are not lossy here)."""
        idx = np.asarray(idx, dtype=np.intp)
        xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
        if self.faults is not None or not len(idx) or len(np.unique(idx)) < len(idx):
            for k, i in enumerate(idx.tolist()):
                self.go_to(i, xyz[k], duration_s)
            return
        self.sent["hl"] += len(idx)
        up = self._up_mask()[idx]
        ids, p = idx[up], xyz[up]
        m = len(ids)
        if not m:
            return
        u = self._jitter * self._doubles(m) if self._jitter else np.zeros(m)
        now = self.clock.now()
        t = np.maximum(((now + self._sp_lat) + u) + 0.0, self._last_cmd_t[ids])  # in send order per link
        self._last_cmd_t[ids] = t
        seq = self._next_seq(m)
        self._entry(now, float(t.min())).add_many(t, seq, GOTO, ids, np.column_stack([p, np.full(m, duration_s)]))

    def notify_setpoint_stop(self, i: int) -> None:
        self._schedule(i, lambda: self.fleet.notify_setpoint_stop(i))

    def emergency_stop(self, i: int) -> None:
        self._schedule(i, lambda: self.fleet.emergency_stop(i))

    def keepalive(self, i: int) -> None:
        self.sent["keepalive"] += 1
        self._schedule(i, None, lossy=True, kind=KEEPALIVE)

    def keepalives(self, idx: list[int] | np.ndarray) -> None:
        """`keepalive(i)` for every i of idx, in that order: one call for the fleet (FlightLoop uses it when the
        radio has it). Distinct drones without faults are queued vectorised, with the same draws."""
        idx = np.asarray(idx, dtype=np.intp)
        if self.faults is None and len(idx) and len(np.unique(idx)) == len(idx):
            self._send_drawn(idx, None, KEEPALIVE)
            return
        for i in idx.tolist():
            self.keepalive(i)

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
