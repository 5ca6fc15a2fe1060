"""The virtual Crazyflie's parameter port (firmware param_task.c, param_logic.c): TOC, read, write and the misc
channel (extended types, persistent storage, default values), as cflib >= 0.1.32 uses them.

Why apart from `firmware`: the misc channel has a dozen reply formats of its own, and cflib waits on every
one of them (a missing reply stalls its connection). Parameters whose writes act on the drone (estimator
reset, emergency stop) call back into the firmware.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from cfflock.sim.vcf import crtp
from cfflock.sim.vcf.crtp import PARAM_TOC, Packet, ParamVar
from cfflock.sim.vcf.drone import DroneFirmware

#: (drone, parameter, new value, arrival time) -> None: what a write does beyond storing the value
OnWrite = Callable[[DroneFirmware, ParamVar, float, float], None]


class ParamService:
    """The parameter port of every drone; `on_write` is the firmware's hook for writes with side effects."""

    def __init__(self, toc: Callable[[str, Packet], list[bytes]], on_write: OnWrite) -> None:
        self._toc = toc
        self._on_write = on_write

    def handle(self, d: DroneFirmware, pk: Packet, now: float) -> list[bytes]:
        chan, p = pk.channel, pk.payload
        if chan == crtp.CHAN_PARAM_TOC:
            return self._toc("param", pk)
        if chan == crtp.CHAN_PARAM_MISC:
            return self._misc(d, p)
        if len(p) < 2:
            return []
        pid = struct.unpack_from(crtp.FMT_U16, p)[0]
        if pid >= len(PARAM_TOC):
            return []
        var = PARAM_TOC[pid]
        if chan == crtp.CHAN_PARAM_READ:  # [id, status, value]
            return [crtp.packet(crtp.PORT_PARAM, chan,
                                p[:2] + bytes([crtp.PARAM_READ_OK]) + crtp.pack_param(var, d.params[pid]))]
        if chan == crtp.CHAN_PARAM_WRITE:  # apply, echo; a read-only parameter gets no reply
            if var.readonly:
                return []
            value = crtp.unpack_param(var, p[2:])
            d.params[pid] = value
            echo = crtp.packet(crtp.PORT_PARAM, chan, p[:2] + crtp.pack_param(var, value))
            self._on_write(d, var, value, now)
            return [echo]
        return []

    @staticmethod
    def _reply(p: bytes, body: bytes) -> list[bytes]:
        """A misc reply: the request's command and id, then `body`."""
        return [crtp.packet(crtp.PORT_PARAM, crtp.CHAN_PARAM_MISC, bytes(p[:3]) + body)]

    def _misc(self, d: DroneFirmware, p: bytes) -> list[bytes]:
        if len(p) < 3:
            return []
        cmd = p[0]
        pid = struct.unpack_from(crtp.FMT_U16, p, 1)[0]
        var = PARAM_TOC[pid] if pid < len(PARAM_TOC) else None
        if cmd == crtp.MISC_GET_EXTENDED_TYPE_V2:  # [cmd, id, 0, extended type] or [cmd, id, ENOENT]
            if var is None or not var.persistent:
                return self._reply(p, bytes([crtp.ENOENT]))
            return self._reply(p, bytes([0, crtp.PARAM_EXTENDED_PERSISTENT]))
        if cmd == crtp.MISC_GET_EXTENDED_TYPE:  # deprecated v1: [cmd, id, extended type | PARAM_NOT_FOUND]
            ok = var is not None and var.persistent
            return self._reply(p, bytes([crtp.PARAM_EXTENDED_PERSISTENT if ok else crtp.PARAM_NOT_FOUND]))
        if var is None:
            return self._reply(p, bytes([crtp.ENOENT if cmd != crtp.MISC_PERSISTENT_GET_STATE
                                         else crtp.PARAM_NOT_FOUND]))
        if cmd == crtp.MISC_PERSISTENT_STORE:
            if not var.persistent:
                return self._reply(p, bytes([crtp.ENOENT]))
            d.stored[pid] = d.params[pid]
            return self._reply(p, bytes([0]))
        if cmd == crtp.MISC_PERSISTENT_CLEAR:
            d.stored.pop(pid, None)
            return self._reply(p, bytes([0]))
        if cmd == crtp.MISC_PERSISTENT_GET_STATE:  # [cmd, id, state, default, (stored)]
            body = crtp.pack_param(var, var.default)
            if pid in d.stored:
                return self._reply(p, bytes([crtp.PERSISTENT_STORED]) + body + crtp.pack_param(var, d.stored[pid]))
            return self._reply(p, bytes([crtp.PERSISTENT_NOT_STORED]) + body)
        if cmd in (crtp.MISC_GET_DEFAULT_VALUE, crtp.MISC_GET_DEFAULT_VALUE_V2):  # read-only: no default
            v2 = cmd == crtp.MISC_GET_DEFAULT_VALUE_V2
            if var.readonly:
                return self._reply(p, bytes([crtp.ENOENT if v2 else crtp.PARAM_NOT_FOUND]))
            return self._reply(p, (bytes([0]) if v2 else b"") + crtp.pack_param(var, var.default))
        return []  # MISC_SETBYNAME and unknown commands: not emulated
