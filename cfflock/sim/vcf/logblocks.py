"""The virtual Crazyflie's log subsystem (firmware log.c): block commands on the log port and the log task
that samples every variable of `crtp.LOG_TOC` at each block's period.

Why apart from `firmware`: it is the one subsystem with state that runs on its own clock (block periods, the
link-loss reset), and the one cflib exercises hardest (TOC, v2 create/append, the error codes it maps). The
onboard values it samples (variances, Loco mode, power state) are `onboard`'s.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Protocol

import numpy as np

from cfflock.sim.vcf import crtp
from cfflock.sim.vcf.crtp import LOG_TOC, Packet
from cfflock.sim.vcf.drone import DroneFirmware, LogBlock

if TYPE_CHECKING:
    import threading

    from cfflock.sim.fleet import SimFleet

LINK_TIMEOUT_S = 1.0  # CONFIG_RADIO_ACTIVITY_TIMEOUT_MS: no packet for 1 s → the firmware resets its log blocks
LOG_GRID_S = 0.01  # log periods are multiples of 10 ms; estimates are sampled on this grid
RSSI = 35.0  # radio.rssi: a good link, always
_NAMES = [v.full for v in LOG_TOC]


class Firmware(Protocol):
    """What the log task needs of its firmware (cfflock.sim.vcf.firmware.Firmware)."""

    fleet: SimFleet
    lock: threading.Lock
    t0: float

    def fleet_time(self, now: float) -> float: ...

    def advance(self, now: float) -> None: ...

    def toc(self, kind: str, pk: Packet) -> list[bytes]: ...


class LogService:
    """The log port of every drone of one `Firmware` (which owns the fleet, its lock and the time base)."""

    def __init__(self, fw: Firmware, link_timeout_s: float | None = LINK_TIMEOUT_S) -> None:
        self.fw = fw
        self.link_timeout_s = link_timeout_s
        self._est_t = -math.inf
        self._est = fw.fleet.pos.copy()

    # ------------------------------------------------------------------ the log task
    def _estimates(self, tq: float) -> np.ndarray:
        """Onboard estimates on the 10 ms grid; caller holds the lock.

        The LPS error is sampled once per grid time for the whole fleet (like MockRadio samples per log
        period), so outlier rates per estimate do not scale with the number of drones or blocks.
        """
        if tq > self._est_t:
            fleet = self.fw.fleet
            self._est_t = tq
            err = fleet.sensor.sample(tq) if fleet.sensor is not None else 0.0
            self._est = fleet.pos + err
        return self._est

    def sample(self, d: DroneFirmware, t_due: float, now: float) -> list[float]:
        """Every log variable of drone d, in LOG_TOC order."""
        fw = self.fw
        i, f = d.index, fw.fleet
        tq = math.floor(fw.fleet_time(t_due) / LOG_GRID_S + 1e-6) * LOG_GRID_S
        with fw.lock:
            fw.advance(now)
            est = self._estimates(tq)[i]
            vel = f.vel[i].tolist()
            vbat = f.vbat(i)
            sup = f.supervisor_info(i)
            charge = float(f.charge[i])
        x, y, z = est.tolist()
        ob = d.onboard
        vx, vy, vz, vpx, vpy, vpz = ob.estimator.values(now)
        v = {
            "stateEstimate.x": x, "stateEstimate.y": y, "stateEstimate.z": z, "stateEstimate.yaw": f.yaw_deg(i),
            "stateEstimate.vx": vel[0], "stateEstimate.vy": vel[1], "stateEstimate.vz": vel[2],
            "stateEstimate.roll": 0.0, "stateEstimate.pitch": 0.0,
            "stateEstimateZ.x": x * 1000, "stateEstimateZ.y": y * 1000, "stateEstimateZ.z": z * 1000,
            "stateEstimateZ.vx": vel[0] * 1000, "stateEstimateZ.vy": vel[1] * 1000, "stateEstimateZ.vz": vel[2] * 1000,
            "pm.vbat": vbat, "pm.state": float(ob.pm.state), "pm.batteryLevel": max(0.0, min(1.0, charge)) * 100.0,
            "supervisor.info": float(sup), "kalman.varX": vx, "kalman.varY": vy, "kalman.varZ": vz,
            "kalman.varPX": vpx, "kalman.varPY": vpy, "kalman.varPZ": vpz, "loco.mode": float(ob.loco.running),
            "radio.rssi": RSSI, "radio.isConnected": 1.0 if now - d.last_rx < LINK_TIMEOUT_S else 0.0,
        }
        return [v[name] for name in _NAMES]

    def due(self, d: DroneFirmware, now: float) -> tuple[list[bytes], float]:
        """The log data packets of drone d due by `now`, and when the next one is due."""
        if not d.blocks:
            return [], math.inf
        if self.link_timeout_s is not None and now - d.last_rx > self.link_timeout_s:
            d.blocks.clear()  # the firmware resets every log block on link loss (log.c)
            return [], math.inf
        out: list[bytes] = []
        nxt = math.inf
        for bid, b in d.blocks.items():
            if not b.running:
                continue
            if b.next_t <= now:
                values = self.sample(d, b.next_t, now)
                ts = int((b.next_t - self.fw.t0) * 1000.0)
                types = [t for t, _ in b.ops]
                out.append(crtp.packet(crtp.PORT_LOG, crtp.CHAN_LOG_DATA,
                                       crtp.log_data(bid, ts, types, [values[k] for _, k in b.ops])))
                b.next_t += b.period
                if b.next_t <= now:  # more than a period late: skip rather than burst
                    b.next_t = now + b.period
            nxt = min(nxt, b.next_t)
        return out, nxt

    # ------------------------------------------------------------------ the log port
    def handle(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        chan, p = pk.channel, pk.payload
        if chan == crtp.CHAN_LOG_TOC:
            return self.fw.toc("log", pk)
        if chan != crtp.CHAN_LOG_SETTINGS or not p:
            return []
        cmd = p[0]

        def reply(bid: int, err: int) -> list[bytes]:
            return [crtp.packet(crtp.PORT_LOG, crtp.CHAN_LOG_SETTINGS, bytes([cmd, bid, err]))]

        if cmd == crtp.LOG_RESET:
            d.blocks.clear()
            return reply(0, 0)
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
                    err = self._append_ops(d, LogBlock([]), p[2:], new_id=bid)
            elif bid not in d.blocks:
                err = crtp.ENOENT
            else:
                err = self._append_ops(d, d.blocks[bid], p[2:])
        elif cmd == crtp.LOG_START and len(p) >= 3:
            b = d.blocks.get(bid)
            if b is None:
                err = crtp.ENOENT
            else:
                b.period = max(1, p[2]) * crtp.LOG_PERIOD_UNIT_S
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
        return reply(bid, err)

    @staticmethod
    def _append_ops(d: DroneFirmware, b: LogBlock, raw: bytes, new_id: int | None = None) -> int:
        """Add (type, id u16) triples to a block, checking them all first (no partial append)."""
        if len(raw) % crtp.LOG_OP_SIZE:
            return crtp.ENOEXEC
        ops = []
        for k in range(0, len(raw), crtp.LOG_OP_SIZE):
            t, vid = struct.unpack_from(crtp.FMT_LOG_OP, raw, k)
            if vid >= len(LOG_TOC):
                return crtp.ENOENT
            fetch = t & crtp.FETCH_TYPE_MASK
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
