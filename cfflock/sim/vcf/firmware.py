"""The virtual Crazyflie's firmware: what each CRTP port does with a packet (docs/vcf.md, "What is emulated").

Why a room of its own: the server only moves datagrams and runs threads; this module is the protocol, one
handler per CRTP port as cflib's `cflib/crazyflie/` has one module per subsystem, with every port, channel and
command named in `crtp`. The flight rules themselves are `SimFleet`'s: a handler decodes a packet and calls
the fleet under `Firmware.lock`, after advancing it to the packet's arrival time. Nothing here owns a socket
or a thread, so the tests drive `handle` directly. The log port and the log task are in `logblocks`.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from cfflock.sim.fleet import DroneMode, SimFleet
from cfflock.sim.vcf import crtp
from cfflock.sim.vcf.crtp import PARAM_INDEX, Packet, ParamVar
from cfflock.sim.vcf.drone import DroneFirmware
from cfflock.sim.vcf.logblocks import LINK_TIMEOUT_S, LogService
from cfflock.sim.vcf.params import ParamService

T = TypeVar("T")
Handler = Callable[["DroneFirmware", Packet, float], list[bytes]]


class Firmware:
    """The firmware of every drone of one `SimFleet`; see the module docstring.

    `lock` guards the fleet: every caller (the handlers here, the server's simulation thread, `truth`)
    advances the fleet to the wall-clock time of its call before reading or commanding it.
    """

    def __init__(self, fleet: SimFleet, link_timeout_s: float | None = LINK_TIMEOUT_S,
                 platform: str = "cf21") -> None:
        self.fleet = fleet
        self.lock = threading.Lock()
        self.t0 = time.monotonic()  # boot time; re-based by boot() so handle() works before the server starts
        self.fleet_t0 = fleet.t
        self.device_type, arming = crtp.PLATFORMS[platform]
        if arming and not fleet.arming_required:
            raise ValueError(f"platform {platform} needs a fleet built with arming_required=True")
        self.logs = LogService(self, link_timeout_s)
        self.params = ParamService(self.toc, self._param_written)
        self._ports: dict[int, Handler] = {
            crtp.PORT_LINK: self._link,
            crtp.PORT_PLATFORM: self._platform,
            crtp.PORT_LOG: self.logs.handle,
            crtp.PORT_PARAM: self.params.handle,
            crtp.PORT_MEM: self._mem,
            crtp.PORT_GENERIC_COMMANDER: self._generic_commander,
            crtp.PORT_COMMANDER: self._commander,
            crtp.PORT_HL_COMMANDER: self._hl_commander,
            crtp.PORT_SUPERVISOR: self._supervisor,
            crtp.PORT_LOCALIZATION: self._localization,
        }

    # ------------------------------------------------------------------ time and the fleet
    def boot(self, now: float) -> None:
        """Wall-clock time `now` becomes the fleet's current time (and the log timestamps' zero)."""
        self.t0 = now
        self.fleet_t0 = self.fleet.t

    def fleet_time(self, now: float) -> float:
        return self.fleet_t0 + (now - self.t0)

    def advance(self, now: float) -> None:
        """Caller holds the lock. Commands act at their arrival time, so advance first."""
        t = self.fleet_time(now)
        if t > self.fleet.t:
            self.fleet.advance_to(t)

    def command(self, fn: Callable[[], T], now: float) -> T:
        """`fn()` on the fleet as it is at `now`."""
        with self.lock:
            self.advance(now)
            return fn()

    def snapshot(self, now: float) -> dict[str, Any]:
        """The fleet's ground truth at `now` as JSON-ready lists (the truth channel's drone half)."""
        with self.lock:
            self.advance(now)
            f = self.fleet
            return {
                "t": f.t,
                "pos": f.pos.tolist(),
                "vel": f.vel.tolist(),
                "mode": [DroneMode(int(m)).name for m in f.mode],
                "locked": f.locked.tolist(),
                "crashes": f.crashes.tolist(),
                "supervisor": [f.supervisor_info(i) for i in range(f.n)],
                "vbat": f.vbats().tolist(),
            }

    def reboot(self, d: DroneFirmware, now: float) -> None:
        """Power cycle: SimFleet.reboot (latches cleared), log blocks and params reset, stored params loaded."""
        self.command(lambda: self.fleet.reboot(d.index), now)
        d.power_cycle(now)

    def tick(self, drones: list[DroneFirmware], now: float) -> list[DroneFirmware]:
        """Run every drone's onboard state machines (Loco deck, filter, power manager); returns the drones the
        power manager shut down just now (their motors stop; the server takes their radio off)."""
        off: list[DroneFirmware] = []
        if all(now < d.onboard.next_tick for d in drones):
            return off
        low, crit = PARAM_INDEX["pm.lowVoltage"], PARAM_INDEX["pm.criticalLowVoltage"]
        mode = PARAM_INDEX["loco.mode"]
        with self.lock:
            self.advance(now)
            vbat = self.fleet.vbats()
            for d in drones:
                if d.onboard.tick(now, int(d.params[mode]), float(vbat[d.index]), d.params[low], d.params[crit]):
                    self.fleet.power_off(d.index)
                    off.append(d)
        return off

    # ------------------------------------------------------------------ protocol
    def handle(self, d: DroneFirmware, data: bytes, now: float) -> list[bytes]:
        """Replies (whole datagrams) to one datagram from the client; may call into the fleet.

        Raises struct.error, IndexError or ValueError on a malformed packet (the server drops and logs it)."""
        pk = crtp.parse(data)
        handler = self._ports.get(pk.port)
        return handler(d, pk, now) if handler is not None else []

    def _link(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        chan, p = pk.channel, pk.payload
        if chan == crtp.CHAN_LINK_ECHO:
            return [pk.raw]  # echo (cflib's ping, for latency)
        if chan == crtp.CHAN_LINK_SOURCE and p[:1] == bytes([crtp.LINK_SOURCE_REQUEST]):
            return [crtp.packet(crtp.PORT_LINK, crtp.CHAN_LINK_SOURCE, crtp.LINK_SOURCE)]
        if chan == crtp.CHAN_LINK_NULL:
            return [crtp.null_packet()]  # answer the scan probe so scan_interfaces finds us
        return []

    def _platform(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        chan, p = pk.channel, pk.payload
        cmd = p[0] if p else None
        if chan == crtp.CHAN_PLATFORM_VERSION:
            if cmd == crtp.VERSION_GET_PROTOCOL:
                return [crtp.packet(crtp.PORT_PLATFORM, chan, crtp.protocol_version_reply())]
            if cmd in (crtp.VERSION_GET_FIRMWARE, crtp.VERSION_GET_DEVICE_TYPE):
                text = crtp.FIRMWARE_TAG if cmd == crtp.VERSION_GET_FIRMWARE else self.device_type
                return [crtp.packet(crtp.PORT_PLATFORM, chan, crtp.version_string_reply(cmd, text))]
            return []
        if chan == crtp.CHAN_PLATFORM_COMMAND and cmd == crtp.PLATFORM_REQUEST_ARMING:  # legacy: [cmd, ok, armed]
            if len(p) < 2:
                return [crtp.packet(crtp.PORT_PLATFORM, chan, bytes([cmd, 0, int(self.fleet.armed[d.index])]))]
            ok, armed = self.command(lambda: self.fleet.arm(d.index, bool(p[1])), now)
            return [crtp.packet(crtp.PORT_PLATFORM, chan, bytes([cmd, int(ok), int(armed)]))]
        if chan == crtp.CHAN_PLATFORM_COMMAND and cmd == crtp.PLATFORM_REQUEST_CRASH_RECOVERY:  # legacy recovery
            return [crtp.packet(crtp.PORT_PLATFORM, chan, bytes([cmd, *self._recover(d)]))]
        return []

    def _recover(self, d: DroneFirmware) -> tuple[int, int]:
        """supervisorRequestCrashRecovery(true): the crashed flag clears, (success, not crashed); a crash that
        locked the drone (a hard ground contact here) stays locked until a reboot."""
        self.fleet.crashed[d.index] = False
        return 1, 1

    @staticmethod
    def toc(kind: str, pk: Packet) -> list[bytes]:
        """The TOC channel of the log and param ports: TOC info and items (v2)."""
        p = pk.payload
        if p[:1] == bytes([crtp.TOC_INFO_V2]):
            return [crtp.packet(pk.port, pk.channel, crtp.toc_info_v2(kind))]
        if p[:1] == bytes([crtp.TOC_ITEM_V2]) and len(p) >= 3:
            item = crtp.toc_item_v2(kind, struct.unpack_from(crtp.FMT_U16, p, 1)[0])
            return [crtp.packet(pk.port, pk.channel, item)] if item is not None else []
        return []

    def _param_written(self, d: DroneFirmware, var: ParamVar, value: float, now: float) -> None:
        """Parameter writes that act at once: the estimator reset (the flag reads back 0 once it is done, as
        estimator_kalman.c clears it) and the emergency stop."""
        if var.full == "kalman.resetEstimation" and value:
            d.onboard.estimator.reset(now)
            d.params[PARAM_INDEX[var.full]] = 0
        elif var.full == "stabilizer.stop" and value:
            self.command(lambda: self.fleet.emergency_stop(d.index), now)

    def _mem(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        """One memory: the HL commander's trajectory memory (crtp_mem.c replies)."""
        chan, p = pk.channel, pk.payload
        if chan == crtp.CHAN_MEM_INFO and p[:1] == bytes([crtp.MEM_INFO_COUNT]):
            return [crtp.packet(crtp.PORT_MEM, chan, bytes([crtp.MEM_INFO_COUNT, 1]))]
        if chan == crtp.CHAN_MEM_INFO and p[:1] == bytes([crtp.MEM_INFO_DETAILS]) and len(p) >= 2:
            return [crtp.packet(crtp.PORT_MEM, chan, crtp.mem_info_details(p[1]))] if p[1] == 0 else []
        if chan in (crtp.CHAN_MEM_READ, crtp.CHAN_MEM_WRITE) and len(p) >= 5:
            mem_id, addr = p[0], struct.unpack_from("<I", p, 1)[0]
            if chan == crtp.CHAN_MEM_READ and len(p) >= 6:  # [id, addr, status, data...]
                n = p[5]
                ok = mem_id == 0 and addr + n <= len(d.traj_mem)
                data = bytes(d.traj_mem[addr:addr + n]) if ok else b""
                return [crtp.packet(crtp.PORT_MEM, chan, p[:5] + bytes([crtp.MEM_STATUS_OK if ok else crtp.EIO])
                                    + data)]
            data = p[5:]  # write: [id, addr, status]
            ok = mem_id == 0 and addr + len(data) <= len(d.traj_mem)
            if ok:
                d.traj_mem[addr:addr + len(data)] = data
            return [crtp.packet(crtp.PORT_MEM, chan, p[:5] + bytes([crtp.MEM_STATUS_OK if ok else crtp.EIO]))]
        return []

    def _hold_target(self, i: int) -> np.ndarray:
        """Where a velocity/hover set-point holds the drone: its streamed reference, else where it is."""
        f = self.fleet
        if f.mode[i] in (DroneMode.STREAM, DroneMode.LEVEL_OUT):
            return f.reference()[i]
        return f.pos[i].copy()

    def _generic_commander(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        i, f, chan, p = d.index, self.fleet, pk.channel, pk.payload
        if not p:
            return []
        if chan == crtp.CHAN_GENERIC_META:
            if p[0] == crtp.META_NOTIFY_SETPOINT_STOP:
                self.command(lambda: f.notify_setpoint_stop(i), now)
            return []
        if chan != crtp.CHAN_GENERIC_SETPOINT:
            return []
        typ = p[0]
        if typ == crtp.SETPOINT_POSITION:
            x, y, z, yaw = struct.unpack_from(crtp.FMT_SETPOINT, p, 1)
            self.command(lambda: f.position_setpoint(i, np.array([x, y, z]), yaw), now)
        elif typ == crtp.SETPOINT_STOP:
            self.command(lambda: f.stop_setpoint(i), now)
        elif typ == crtp.SETPOINT_VELOCITY_WORLD:  # hold position (velocity flight is not modelled)
            struct.unpack_from(crtp.FMT_SETPOINT, p, 1)
            self.command(lambda: f.position_setpoint(i, self._hold_target(i), 0.0), now)
        elif typ == crtp.SETPOINT_HOVER:  # hold xy, fly to zdistance
            zdist = struct.unpack_from(crtp.FMT_SETPOINT, p, 1)[3]

            def hover() -> None:
                tgt = self._hold_target(i)
                tgt[2] = zdist
                f.position_setpoint(i, tgt, 0.0)

            self.command(hover, now)
        return []

    def _commander(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        """Legacy RPYT: zero thrust (what close_link sends) means motors off; attitude flight is not modelled."""
        if pk.channel == crtp.CHAN_COMMANDER_RPYT and len(pk.payload) >= struct.calcsize(crtp.FMT_RPYT):
            thrust = struct.unpack_from(crtp.FMT_RPYT, pk.payload)[3]
            if thrust == 0:
                self.command(lambda: self.fleet.stop_setpoint(d.index), now)
        return []

    def _in_group(self, d: DroneFirmware, group: int) -> bool:
        return group == crtp.HL_ALL_GROUPS or bool(group & int(d.params[PARAM_INDEX["hlCommander.groupmask"]]))

    def _hl_commander(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        """Every command is answered with the request's first three bytes and the planner's result code."""
        i, f, p = d.index, self.fleet, pk.payload
        if pk.channel != crtp.CHAN_HL_COMMAND or not p:
            return []
        cmd = p[0]
        ret = 0
        if cmd in (crtp.HL_TAKEOFF2, crtp.HL_LAND2):
            _, grp, h, _yaw, _cur, dur = struct.unpack_from(crtp.FMT_HL_TAKEOFF_LAND, p)
            if self._in_group(d, grp):
                fn = f.hl_takeoff if cmd == crtp.HL_TAKEOFF2 else f.hl_land
                ret = self.command(lambda: fn(i, h, dur), now)
            elif not f.armed[i]:
                ret = crtp.EBUSY  # isBlocked is checked before the group
        elif cmd == crtp.HL_STOP:
            if self._in_group(d, p[1] if len(p) > 1 else crtp.HL_ALL_GROUPS):
                ret = self.command(lambda: f.hl_stop(i), now)
        elif cmd in (crtp.HL_GOTO2, crtp.HL_GOTO):
            if cmd == crtp.HL_GOTO2:
                _, grp, rel, _lin, x, y, z, _yaw, dur = struct.unpack_from(crtp.FMT_HL_GOTO2, p)
            else:
                _, grp, rel, x, y, z, _yaw, dur = struct.unpack_from(crtp.FMT_HL_GOTO, p)
            if self._in_group(d, grp):

                def goto() -> int:
                    goal = np.array([x, y, z])
                    if rel:
                        goal += f.reference()[i] if f.mode[i] == DroneMode.HL else f.pos[i]
                    return f.hl_goto(i, goal, dur)

                ret = self.command(goto, now)
        elif cmd == crtp.HL_SET_GROUP_MASK and len(p) >= 2:
            d.params[PARAM_INDEX["hlCommander.groupmask"]] = p[1]
        elif cmd == crtp.HL_DEFINE_TRAJECTORY:
            ret = 0 if len(p) > 1 and p[1] < crtp.NUM_TRAJECTORY_DEFINITIONS else crtp.ENOEXEC
        elif cmd not in (crtp.HL_START_TRAJECTORY, crtp.HL_START_TRAJECTORY2, crtp.HL_SPIRAL):
            ret = crtp.ENOEXEC  # handleCommand's default
        # start_trajectory(2), spiral: accepted and not flown (trajectories are not evaluated)
        return [crtp.packet(crtp.PORT_HL_COMMANDER, crtp.CHAN_HL_COMMAND, crtp.hl_reply(p, ret))]

    def _supervisor(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        i, f, chan, p = d.index, self.fleet, pk.channel, pk.payload
        if not p:
            return []
        cmd = p[0]
        if chan == crtp.CHAN_SUPERVISOR_INFO:
            bits = self.command(lambda: f.supervisor_info(i), now)
            if cmd == crtp.SUP_GET_STATE_BITFIELD:
                return [crtp.packet(crtp.PORT_SUPERVISOR, chan,
                                    bytes([crtp.SUP_RESPONSE | cmd]) + struct.pack(crtp.FMT_U16, bits))]
            if crtp.SUP_FIRST_BIT_QUERY <= cmd <= crtp.SUP_LAST_BIT_QUERY:
                bit = (bits >> (cmd - crtp.SUP_FIRST_BIT_QUERY)) & 1
                return [crtp.packet(crtp.PORT_SUPERVISOR, chan, bytes([crtp.SUP_RESPONSE | cmd, bit]))]
            return []
        if chan == crtp.CHAN_SUPERVISOR_COMMAND:
            if cmd == crtp.SUP_ARM_SYSTEM and len(p) >= 2:  # supervisorRequestArming: [ok, armed]
                ok, armed = self.command(lambda: f.arm(i, bool(p[1])), now)
                return [crtp.packet(crtp.PORT_SUPERVISOR, chan, bytes([crtp.SUP_RESPONSE | cmd, int(ok), int(armed)]))]
            if cmd == crtp.SUP_RECOVER_SYSTEM:  # crash recovery: [ok, not crashed]; a lock needs a reboot
                return [crtp.packet(crtp.PORT_SUPERVISOR, chan, bytes([crtp.SUP_RESPONSE | cmd, *self._recover(d)]))]
            if cmd == crtp.SUP_EMERGENCY_STOP:
                self.command(lambda: f.emergency_stop(i), now)
            elif cmd == crtp.SUP_EMERGENCY_STOP_WATCHDOG:
                self.command(lambda: f.estop_watchdog(i), now)
        return []

    def _localization(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        """The legacy emergency stop on the generic channel (protocol < 12)."""
        p = pk.payload
        if pk.channel == crtp.CHAN_LOC_GENERIC and p:
            if p[0] == crtp.LOC_EMERGENCY_STOP:
                self.command(lambda: self.fleet.emergency_stop(d.index), now)
            elif p[0] == crtp.LOC_EMERGENCY_STOP_WATCHDOG:
                self.command(lambda: self.fleet.estop_watchdog(d.index), now)
        return []
