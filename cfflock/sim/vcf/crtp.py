"""CRTP packet helpers and the virtual Crazyflie's TOCs (cflib-notes §6).

Pure functions over bytes: no sockets, no time. The virtual fleet (`cfflock.sim.vcf.server`) builds every reply
with these, and the tests use them to talk to a drone without cflib. Integers are little-endian, as on
the Crazyflie.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import NamedTuple

# ports (cflib CRTPPort)
PORT_CONSOLE, PORT_PARAM, PORT_COMMANDER, PORT_MEM, PORT_LOG = 0, 2, 3, 4, 5
PORT_LOCALIZATION, PORT_GENERIC_COMMANDER, PORT_HL_COMMANDER, PORT_SUPERVISOR = 6, 7, 8, 9
PORT_PLATFORM, PORT_LINK = 13, 15

# link control port (15)
CHAN_LINK_ECHO, CHAN_LINK_SOURCE, CHAN_LINK_NULL = 0, 1, 3  # ping echo, "Bitcraze Crazyflie", scan probe 0xFF
LINK_SOURCE_REQUEST = 0
LINK_SOURCE = b"Bitcraze Crazyflie".ljust(30, b"\0")

# platform port (13): cflib platformservice, firmware platformservice.c
CHAN_PLATFORM_COMMAND, CHAN_PLATFORM_VERSION = 0, 1
PLATFORM_REQUEST_ARMING, PLATFORM_REQUEST_CRASH_RECOVERY = 1, 2  # legacy (protocol < 12) supervisor requests
VERSION_GET_PROTOCOL, VERSION_GET_FIRMWARE, VERSION_GET_DEVICE_TYPE = 0, 1, 2
PROTOCOL_VERSION = 12  # CRTP_PROTOCOL_VERSION (crtp.h); 12 enables the supervisor port in cflib
FMT_PROTOCOL_REPLY = "<Bi"  # versionCommandProcess: the command byte, then an int32 version (5 bytes)
FIRMWARE_TAG = "2026.08"  # V_STAG of the modelled release
#: platform -> (getDeviceTypeName, CONFIG_MOTORS_REQUIRE_ARMING) (platform_*.c, configs/*_defconfig)
PLATFORMS: dict[str, tuple[str, bool]] = {
    "cf21": ("Crazyflie 2.1", False),
    "cf21bl": ("Crazyflie 2.1 Brushless", True),
    "bolt": ("Crazyflie Bolt", True),
}

# log port (5): cflib log
CHAN_LOG_TOC, CHAN_LOG_SETTINGS, CHAN_LOG_DATA = 0, 1, 2
LOG_CREATE, LOG_APPEND, LOG_DELETE, LOG_START, LOG_STOP, LOG_RESET, LOG_CREATE_V2, LOG_APPEND_V2 = range(8)
LOG_PERIOD_UNIT_S = 0.01  # LOG_START's period byte counts 10 ms
LOG_MAX_BLOCKS, LOG_MAX_OPS, LOG_MAX_LEN = 16, 128, 26
TOC_ITEM_V2, TOC_INFO_V2 = 2, 3  # TOC commands on channel 0 of the log and param ports

# param port (2): cflib param, firmware param_task.c / param_logic.c
CHAN_PARAM_TOC, CHAN_PARAM_READ, CHAN_PARAM_WRITE, CHAN_PARAM_MISC = 0, 1, 2, 3
(MISC_SETBYNAME, MISC_VALUE_UPDATED, MISC_GET_EXTENDED_TYPE, MISC_PERSISTENT_STORE, MISC_PERSISTENT_GET_STATE,
 MISC_PERSISTENT_CLEAR, MISC_GET_DEFAULT_VALUE, MISC_GET_EXTENDED_TYPE_V2, MISC_GET_DEFAULT_VALUE_V2) = range(9)
PARAM_EXTENDED_PERSISTENT = 1  # extended_type bit: PARAM_PERSISTENT >> 8
PERSISTENT_NOT_STORED, PERSISTENT_STORED, PARAM_NOT_FOUND = 0, 1, 2

# memory port (4): cflib mem, firmware crtp_mem.c
CHAN_MEM_INFO, CHAN_MEM_READ, CHAN_MEM_WRITE = 0, 1, 2
MEM_INFO_COUNT, MEM_INFO_DETAILS = 1, 2  # MEM_CMD_GET_NBR, MEM_CMD_GET_INFO
MEM_TYPE_TRAJ = 0x12  # the HL commander's trajectory memory (crtp_commander_high_level.c), the one memory served
MEM_TRAJ_SIZE = 4096  # TRAJECTORY_MEMORY_SIZE
MEM_SERIAL_LEN = 8  # "the old library expects at least 8 bytes of serial number"
MEM_STATUS_OK, EIO = 0, 5

# legacy commander port (3): one RPYT set-point, `<fffH` roll, pitch, yaw rate, thrust
CHAN_COMMANDER_RPYT = 0
RPYT_LEN = 14

# generic commander port (7): cflib commander
CHAN_GENERIC_SETPOINT, CHAN_GENERIC_META = 0, 1
SETPOINT_STOP, SETPOINT_POSITION, SETPOINT_VELOCITY_WORLD, SETPOINT_HOVER = 0, 7, 8, 10
META_NOTIFY_SETPOINT_STOP = 0

# high-level commander port (8), channel 0: cflib HighLevelCommander.COMMAND_*
CHAN_HL_COMMAND = 0
HL_SET_GROUP_MASK, HL_STOP, HL_GOTO, HL_TAKEOFF2, HL_LAND2, HL_GOTO2 = 0, 3, 4, 7, 8, 12
HL_START_TRAJECTORY, HL_DEFINE_TRAJECTORY, HL_SPIRAL, HL_START_TRAJECTORY2 = 5, 6, 11, 13
HL_ALL_GROUPS = 0
HL_REPLY_LEN = 4  # crtpCommanderHighLevelTask: the request's first 3 bytes, then the result in byte 3
NUM_TRAJECTORY_DEFINITIONS = 10

# supervisor port (9): cflib supervisor
CHAN_SUPERVISOR_INFO, CHAN_SUPERVISOR_COMMAND = 0, 1
SUP_GET_STATE_BITFIELD = 0x0C  # the whole supervisor.info; 0x01..0x0B ask for one bit (cmd - 1)
SUP_FIRST_BIT_QUERY, SUP_LAST_BIT_QUERY = 0x01, 0x0B
SUP_ARM_SYSTEM, SUP_RECOVER_SYSTEM, SUP_EMERGENCY_STOP, SUP_EMERGENCY_STOP_WATCHDOG = 0x01, 0x02, 0x03, 0x04
SUP_RESPONSE = 0x80  # a reply's command byte is the request's | 0x80

# localization port (6), generic channel: the legacy emergency stop (protocol < 12)
CHAN_LOC_GENERIC = 1
LOC_EMERGENCY_STOP, LOC_EMERGENCY_STOP_WATCHDOG = 3, 4

# packet formats (struct, little-endian as on the Crazyflie)
FMT_U16 = "<H"  # TOC index, param id, supervisor.info
FMT_RPYT = "<fffH"  # roll, pitch, yaw rate, thrust
FMT_SETPOINT = "<ffff"  # generic set-point body after the type byte: x, y, z, yaw (or vx, vy, yawrate, z)
FMT_HL_TAKEOFF_LAND = "<BBff?f"  # cmd, group, height, yaw, use current yaw, duration
FMT_HL_GOTO = "<BBBfffff"  # cmd, group, relative, x, y, z, yaw, duration
FMT_HL_GOTO2 = "<BBBBfffff"  # cmd, group, relative, linear, x, y, z, yaw, duration
FMT_LOG_OP = "<BH"  # one log block variable: fetch type (low nibble), TOC index
LOG_OP_SIZE = 3
FETCH_TYPE_MASK = 0x0F

PARAM_READ_OK = 0  # status byte of a param read reply

# the virtual fleet's truth/control socket (base port - 1; not CRTP): this datagram asks for the truth as JSON
TRUTH_REQUEST = b"TRUTH?"

# errno values cflib maps (any other makes cflib raise KeyError); EBUSY: the HL planner is blocked
ENOENT, E2BIG, ENOEXEC, ENOMEM, EBUSY, EEXIST = 2, 7, 8, 12, 16, 17

# log type id -> (struct code, size); cflib LogTocElement.types
LOG_TYPES: dict[int, tuple[str, int]] = {
    1: ("B", 1), 2: ("H", 2), 3: ("I", 4), 4: ("b", 1), 5: ("h", 2), 6: ("i", 4), 7: ("f", 4), 8: ("e", 2),
}
LOG_UINT8, LOG_UINT16, LOG_UINT32, LOG_INT8, LOG_INT16, LOG_INT32, LOG_FLOAT, LOG_FP16 = range(1, 9)
_INT_RANGE = {"B": (0, 255), "H": (0, 65535), "I": (0, 2**32 - 1), "b": (-128, 127), "h": (-32768, 32767),
              "i": (-(2**31), 2**31 - 1)}

# param type nibble -> struct code; cflib ParamTocElement.types
PARAM_TYPES: dict[int, str] = {
    0x08: "B", 0x09: "H", 0x0A: "I", 0x0B: "Q", 0x00: "b", 0x01: "h", 0x02: "i", 0x03: "q",
    0x05: "e", 0x06: "f", 0x07: "d",
}
PARAM_UINT8, PARAM_UINT16, PARAM_FLOAT = 0x08, 0x09, 0x06
PARAM_RONLY = 0x40
PARAM_EXTENDED = 0x10  # cflib then asks 2:3 MISC_GET_EXTENDED_TYPE_V2 for each such parameter (persistent ones)


@dataclass(frozen=True)
class LogVar:
    group: str
    name: str
    type_id: int

    @property
    def full(self) -> str:
        return f"{self.group}.{self.name}"


@dataclass(frozen=True)
class ParamVar:
    group: str
    name: str
    meta: int  # type nibble | PARAM_RONLY | PARAM_EXTENDED
    default: float

    @property
    def persistent(self) -> bool:
        """Every extended parameter of firmware 2026.08 is persistent (PARAM_PERSISTENT is the only extension)."""
        return bool(self.meta & PARAM_EXTENDED)

    @property
    def full(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def code(self) -> str:
        return PARAM_TYPES[self.meta & 0x0F]

    @property
    def readonly(self) -> bool:
        return bool(self.meta & PARAM_RONLY)


def _lv(full: str, type_id: int) -> LogVar:
    g, n = full.split(".")
    return LogVar(g, n, type_id)


def _pv(full: str, meta: int, default: float) -> ParamVar:
    g, n = full.split(".")
    return ParamVar(g, n, meta, default)


#: The log TOC, in index order. Values come from `logblocks.LogService.sample`.
LOG_TOC: tuple[LogVar, ...] = (
    *(_lv(f"stateEstimate.{a}", LOG_FLOAT) for a in ("x", "y", "z", "yaw", "vx", "vy", "vz", "roll", "pitch")),
    *(_lv(f"stateEstimateZ.{a}", LOG_INT16) for a in ("x", "y", "z", "vx", "vy", "vz")),
    _lv("pm.vbat", LOG_FLOAT),
    _lv("pm.state", LOG_INT8),
    _lv("pm.batteryLevel", LOG_UINT8),
    _lv("supervisor.info", LOG_UINT16),
    *(_lv(f"kalman.var{a}", LOG_FLOAT) for a in ("X", "Y", "Z")),  # position variance P[X][X] (estimator_kalman.c)
    *(_lv(f"kalman.varP{a}", LOG_FLOAT) for a in ("X", "Y", "Z")),  # velocity variance P[PX][PX]
    _lv("loco.mode", LOG_UINT8),  # the running Loco mode (locodeck.c currentRangingMode)
    _lv("radio.rssi", LOG_UINT8),
    _lv("radio.isConnected", LOG_UINT8),
)

#: The param TOC, in index order (types as in the firmware's PARAM_ADD lines, docs/vcf.md).
PARAM_TOC: tuple[ParamVar, ...] = (
    _pv("kalman.resetEstimation", PARAM_UINT8, 0),
    _pv("stabilizer.estimator", PARAM_UINT8, 2),  # 2 = kalman
    _pv("stabilizer.controller", PARAM_UINT8, 1),  # 1 = PID
    _pv("stabilizer.stop", PARAM_UINT8, 0),  # nonzero: emergency stop (supervisor.c: PARAM_UINT8)
    _pv("loco.mode", PARAM_UINT8, 0),  # the requested mode: 0 auto (locodeck.c userRequestedMode), not persistent
    _pv("commander.enHighLevel", PARAM_UINT8, 0),  # a no-op since 2023 (commander.c)
    _pv("hlCommander.groupmask", PARAM_UINT8, 0),
    _pv("supervisor.tmblChckEn", PARAM_UINT8 | PARAM_EXTENDED, 1),  # PARAM_PERSISTENT
    _pv("deck.bcLoco", PARAM_UINT8 | PARAM_RONLY, 1),
    _pv("pm.lowVoltage", PARAM_FLOAT | PARAM_EXTENDED, 3.2),  # PARAM_PERSISTENT, DEFAULT_BAT_LOW_VOLTAGE
    _pv("pm.criticalLowVoltage", PARAM_FLOAT | PARAM_EXTENDED, 3.0),  # PARAM_PERSISTENT
)

LOG_INDEX = {v.full: i for i, v in enumerate(LOG_TOC)}
PARAM_INDEX = {v.full: i for i, v in enumerate(PARAM_TOC)}


def toc_crc(kind: str, items: tuple[LogVar, ...] | tuple[ParamVar, ...]) -> int:
    """A stable 32-bit hash of a TOC: cflib's cache is keyed by CRC alone, so it must change with the TOC.

    ``kind`` ("log"/"param") is hashed in too, so the two TOCs never share a CRC (and a cache file).
    """
    text = kind + ";" + ";".join(
        f"{v.group}.{v.name}:{v.type_id if isinstance(v, LogVar) else v.meta}" for v in items)
    return zlib.crc32(text.encode())


LOG_CRC = toc_crc("log", LOG_TOC)
PARAM_CRC = toc_crc("param", PARAM_TOC)


# ---------------------------------------------------------------------- header
def header(port: int, channel: int) -> int:
    """CRTP header byte; bits 2-3 set as cflib does (they are the safelink bits on radio)."""
    return ((port & 0x0F) << 4) | 0x0C | (channel & 0x03)


def packet(port: int, channel: int, payload: bytes = b"") -> bytes:
    """One datagram: header byte then payload (cflib >= 0.1.32 UDP framing)."""
    return bytes([header(port, channel)]) + bytes(payload)


class Packet(NamedTuple):
    """One received datagram, decoded: what every firmware handler takes (cflib's CRTPPacket, server side)."""

    port: int
    channel: int
    payload: bytes
    raw: bytes  # the whole datagram (an echo returns it unchanged)


def split(datagram: bytes) -> tuple[int, int, bytes]:
    """(port, channel, payload) of one datagram; raises ValueError when empty."""
    if not datagram:
        raise ValueError("empty datagram")
    b = datagram[0]
    return (b >> 4) & 0x0F, b & 0x03, datagram[1:]


def parse(datagram: bytes) -> Packet:
    """`split` as a Packet; raises ValueError when empty."""
    return Packet(*split(datagram), datagram)


# ---------------------------------------------------------------------- TOC replies
def toc_info_v2(kind: str) -> bytes:
    """Payload of the v2 TOC info reply: log adds max blocks and max ops."""
    if kind == "log":
        return struct.pack("<BHIBB", TOC_INFO_V2, len(LOG_TOC), LOG_CRC, LOG_MAX_BLOCKS, LOG_MAX_OPS)
    return struct.pack("<BHI", TOC_INFO_V2, len(PARAM_TOC), PARAM_CRC)


def protocol_version_reply() -> bytes:
    """13:1 payload: [getProtocolVersion, int32 CRTP_PROTOCOL_VERSION] (platformservice.c, 5 bytes)."""
    return struct.pack(FMT_PROTOCOL_REPLY, VERSION_GET_PROTOCOL, PROTOCOL_VERSION)


def version_string_reply(cmd: int, text: str) -> bytes:
    """13:1 payload of getFirmwareVersion / getDeviceTypeName: the command byte, then the NUL-ended string."""
    return bytes([cmd]) + text.encode()[:28] + b"\0"


def hl_reply(request: bytes, result: int) -> bytes:
    """8:0 payload of the HL commander's answer: the request's first three bytes, then the result code."""
    head = (bytes(request[:3]) + bytes(3))[:3]
    return head + bytes([result & 0xFF])


def mem_info_details(mem_id: int) -> bytes:
    """4:0 payload of MEM_CMD_GET_INFO for the trajectory memory: id, type, size u32, an 8-byte zero serial."""
    return (bytes([MEM_INFO_DETAILS, mem_id, MEM_TYPE_TRAJ]) + struct.pack("<I", MEM_TRAJ_SIZE)
            + bytes(MEM_SERIAL_LEN))


def toc_item_v2(kind: str, index: int) -> bytes | None:
    """Payload of a v2 TOC item reply, or None for an index beyond the TOC (the firmware does not answer)."""
    toc = LOG_TOC if kind == "log" else PARAM_TOC
    if not 0 <= index < len(toc):
        return None
    v = toc[index]
    t = v.type_id if isinstance(v, LogVar) else v.meta
    return struct.pack("<BHB", TOC_ITEM_V2, index, t) + v.group.encode() + b"\0" + v.name.encode() + b"\0"


# ---------------------------------------------------------------------- values
def _cast_int(value: float, code: str) -> int:
    lo, hi = _INT_RANGE[code]
    if not math.isfinite(value):
        return 0
    return max(lo, min(hi, int(value)))  # C truncation, saturated instead of wrapping


def pack_log_value(fetch_type: int, value: float) -> bytes:
    """One log value converted to its fetch type, as the firmware's log task does."""
    code, _ = LOG_TYPES[fetch_type]
    if code in "fe":
        if code == "e" and math.isfinite(value):
            value = max(-65504.0, min(65504.0, value))
        return struct.pack("<" + code, float(value))
    return struct.pack("<" + code, _cast_int(value, code))


def log_block_size(fetch_types: list[int]) -> int:
    return sum(LOG_TYPES[t][1] for t in fetch_types)


def log_data(block_id: int, timestamp_ms: int, fetch_types: list[int], values: list[float]) -> bytes:
    """5:2 payload: block id, 24-bit ms timestamp, values packed in block order."""
    ts = int(timestamp_ms) & 0xFFFFFF
    body = b"".join(pack_log_value(t, v) for t, v in zip(fetch_types, values, strict=True))
    return bytes([block_id, ts & 0xFF, (ts >> 8) & 0xFF, ts >> 16]) + body


def pack_param(var: ParamVar, value: float) -> bytes:
    code = var.code
    if code in "efd":
        return struct.pack("<" + code, float(value))
    bits = struct.calcsize(code) * 8
    lo, hi = (0, 2**bits - 1) if code.isupper() else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    return struct.pack("<" + code, max(lo, min(hi, int(value))))


def unpack_param(var: ParamVar, raw: bytes) -> float:
    """Value of a param write payload; raises struct.error when the length is wrong."""
    return struct.unpack("<" + var.code, raw)[0]


# ---------------------------------------------------------------------- commands (client side, for tests)
def position_setpoint(x: float, y: float, z: float, yaw_deg: float) -> bytes:
    return packet(PORT_GENERIC_COMMANDER, CHAN_GENERIC_SETPOINT,
                  struct.pack("<B" + FMT_SETPOINT[1:], SETPOINT_POSITION, x, y, z, yaw_deg))


def hl_takeoff(height: float, duration: float, group: int = HL_ALL_GROUPS) -> bytes:
    return packet(PORT_HL_COMMANDER, CHAN_HL_COMMAND,
                  struct.pack(FMT_HL_TAKEOFF_LAND, HL_TAKEOFF2, group, height, 0.0, False, duration))


def hl_land(height: float, duration: float, group: int = HL_ALL_GROUPS) -> bytes:
    return packet(PORT_HL_COMMANDER, CHAN_HL_COMMAND,
                  struct.pack(FMT_HL_TAKEOFF_LAND, HL_LAND2, group, height, 0.0, False, duration))


def hl_goto(x: float, y: float, z: float, duration: float, relative: bool = False,
            group: int = HL_ALL_GROUPS) -> bytes:
    return packet(PORT_HL_COMMANDER, CHAN_HL_COMMAND,
                  struct.pack(FMT_HL_GOTO2, HL_GOTO2, group, relative, False, x, y, z, 0.0, duration))


def ping(value: float = 0.0) -> bytes:
    """cflib's link-statistics ping: an echo request carrying a timestamp."""
    return packet(PORT_LINK, CHAN_LINK_ECHO, b"\0" + struct.pack("<d", value))


def null_packet() -> bytes:
    """The UDP driver's scan probe (0xFF)."""
    return packet(PORT_LINK, CHAN_LINK_NULL)
