"""The virtual fleet's truth and control channel (docs/vcf.md, "Truth and control channel"), and its record of
the ground truth: what the cflib path cannot see.

Why apart from the server: a ground station flying through cflib only sees the drones' estimates (LPS noise
and all); a test that must judge the true separation of the flock, or whether every drone really landed,
asks here. `TruthRecord` watches the truth at every simulation step (the closest pair of airborne drones,
landings) and can also write it to a JSON-lines file; `answer` turns one request into its reply.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from cfflock.sim.physics import AIRBORNE_Z
from cfflock.sim.vcf.crtp import TRUTH_REQUEST
from cfflock.sim.vcf.logblocks import LINK_TIMEOUT_S

if TYPE_CHECKING:
    from cfflock.sim.fleet import SimFleet

#: the `cfflock.sim.vcf.server.VirtualFleet` these functions answer for (not imported: the server imports us)
VirtualFleet = Any

RECORD_PERIOD_S = 0.02  # rows written to a truth log (50 Hz); the closest pair is checked every step


class TruthRecord:
    """The closest true distance between two airborne drones since the last reset, and a truth log."""

    def __init__(self, path: str | Path | None = None) -> None:
        self._file: TextIO | None = open(path, "w") if path else None  # noqa: SIM115 - closed in close()
        self._next_row = -math.inf
        self.reset()

    def reset(self) -> None:
        self.min_dist = math.inf
        self.t_min: float | None = None
        self.pair: list[int] | None = None
        self.steps = 0
        self.airborne_steps = 0
        self.max_airborne = 0

    def observe(self, fleet: SimFleet) -> None:
        """Caller holds the firmware lock: one simulation step's truth."""
        self.steps += 1
        up = np.flatnonzero(fleet.pos[:, 2] > fleet.ground_z + AIRBORNE_Z)
        self.max_airborne = max(self.max_airborne, int(up.size))
        if up.size >= 2:
            self.airborne_steps += 1
            p = fleet.pos[up]
            d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
            d[np.diag_indices(len(up))] = np.inf
            k = int(np.argmin(d))
            a, b = divmod(k, len(up))
            if d[a, b] < self.min_dist:
                self.min_dist, self.t_min, self.pair = float(d[a, b]), float(fleet.t), [int(up[a]), int(up[b])]
        if self._file is not None and fleet.t >= self._next_row:
            self._next_row = fleet.t + RECORD_PERIOD_S
            self._file.write(json.dumps({"t": round(fleet.t, 4), "pos": np.round(fleet.pos, 4).tolist(),
                                         "mode": fleet.mode.tolist()}) + "\n")

    def summary(self) -> dict[str, Any]:
        return {"ok": True, "min_dist": None if self.pair is None else self.min_dist, "t": self.t_min,
                "pair": self.pair, "steps": self.steps, "airborne_steps": self.airborne_steps,
                "max_airborne": self.max_airborne}

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def truth(vf: VirtualFleet) -> dict[str, Any]:
    """The truth reply: the fleet's state (`Firmware.snapshot`) plus each drone's link and onboard state."""
    now = time.monotonic()
    out = vf.firmware.snapshot(now)
    out["link"] = [("off" if not d.powered else "closed" if d.sock is None else
                    "silent" if vf.faults.silent(d.index) else "open") for d in vf.drones]
    out["loco_mode"] = [d.onboard.loco.running for d in vf.drones]
    out["pm_state"] = [d.onboard.pm.state for d in vf.drones]
    out["client"] = [d.client is not None and now - d.last_rx < LINK_TIMEOUT_S for d in vf.drones]
    out["blocks"] = [sorted(b for b, blk in list(d.blocks.items()) if blk.running) for d in vf.drones]
    out["names"] = [d.name for d in vf.drones]
    return out


def answer(vf: VirtualFleet, data: bytes) -> dict[str, Any]:
    """The reply to one datagram on the control socket (JSON requests, or the bare truth request)."""
    try:
        if data.strip() == TRUTH_REQUEST:
            return vf.truth()
        req = json.loads(data)
        op = req.get("op")
        if op == "truth":
            return vf.truth()
        if op == "inject":
            vf.inject(req.get("drone"), req["kind"], duration=req.get("duration"),
                      magnitude=float(req.get("magnitude", 0.0)), rate=float(req.get("rate", 0.0)),
                      at=float(req.get("at", 0.0)))
        elif op == "reboot":
            vf.reboot(req["drone"])
        elif op == "positioning":
            vf.set_positioning(req["drone"], bool(req["on"]))
        elif op == "battery":
            vf.set_battery_offset(req["drone"], float(req["offset"]))
        elif op == "events":
            return {"ok": True, "events": list(vf.events)}
        elif op == "closest":
            with vf.firmware.lock:
                out = vf.record.summary()
                if req.get("reset"):
                    vf.record.reset()
            return out
        else:
            return {"ok": False, "error": f"unknown op {op!r}"}
        return {"ok": True}
    except (ValueError, KeyError, TypeError) as exc:
        return {"ok": False, "error": str(exc)}
