"""One drone's cflib link: driver set-up, the TOC cache, the link's state machine and its log blocks.

Why apart from the adapter (`cflibradio`): this is everything that depends on how cflib connects
(cflib-notes §3, §4, §10). cflib runs every callback on one thread per drone and never times out, so the
callbacks here only flip flags and state under the link's own lock; the adapter keeps the deadlines.
The log blocks are created once per connection, on the drone's sender thread (cflib waits for the
firmware's answer there, which must never stall cflib's own thread).
"""

from __future__ import annotations

import logging
import os
import re
import threading
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cfflock.radio.base import LinkState, RadioUnavailable

if TYPE_CHECKING:
    from cfflock.radio.sender import Sender

#: Bytes of values a log block may carry (30-byte payload minus block id and 3-byte timestamp).
LOG_MAX_BYTES = 26

MAIN_VARS = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw",
             "pm.vbat", "supervisor.info", "pm.state")
REQUIRED_VARS = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z")
#: The Kalman filter's position variances P[X][X], P[Y][Y], P[Z][Z] (estimator_kalman.c). Not varPX/Y/Z: those
#: are velocity variances, 1e-4 right after a reset, and say nothing about where the drone believes it is.
VAR_VARS = ("kalman.varX", "kalman.varY", "kalman.varZ")
#: Logged beside the variances when the TOC has it: the Loco deck's running mode (the parameter is the request).
LOCO_LOG = "loco.mode"
_TYPE_SIZE = {"uint8_t": 1, "int8_t": 1, "uint16_t": 2, "int16_t": 2, "uint32_t": 4, "int32_t": 4,
              "float": 4, "FP16": 2}

_drivers_lock = threading.Lock()
_drivers_ready = False

# cflib's deprecated loc.* wrappers (used only for protocol < 12) warn on every call.
warnings.filterwarnings("ignore", message=r"localization\.send_emergency_stop", category=DeprecationWarning)
warnings.filterwarnings("ignore", message=r"The supervisor subsystem requires", category=UserWarning)


def init_drivers() -> None:
    """`cflib.crtp.init_drivers()` exactly once per process: a second call duplicates every driver class."""
    global _drivers_ready
    with _drivers_lock:
        if _drivers_ready:
            return
        try:
            import cflib.crtp
        except ImportError as exc:  # pragma: no cover - cflib is a hard dependency
            raise RadioUnavailable(f"cflib is not installed ({exc}); pip install 'cflib>=0.1.32,<0.2'") from None
        # cflib logs driver failures with tracebacks; without a handler Python's last-resort handler would
        # print them. We report every failure ourselves (LinkInfo.detail, RadioUnavailable).
        logging.getLogger("cflib").addHandler(logging.NullHandler())
        cflib.crtp.init_drivers()
        _drivers_ready = True


def check_radio_present(links: list[Link]) -> None:
    """radio:// URIs need a Crazyradio: fail before anything is opened, with one line for the CLI."""
    radio_links = [lk for lk in links if lk.uri.startswith("radio://")]
    if not radio_links:
        return
    import cflib.crtp

    try:
        status = str(cflib.crtp.get_interfaces_status().get("radio", ""))
    except Exception as exc:  # noqa: BLE001 - a broken USB stack is "no radio" to the user
        status = f"Crazyradio not usable ({exc})"
    if "not found" in status.lower() or "not usable" in status.lower():
        first = radio_links[0]
        raise RadioUnavailable(f"no Crazyradio found ({status}); {len(radio_links)} drones need one, "
                               f"e.g. {first.id} at {first.uri}")


def link_stats(lk: Link) -> dict[str, Any]:
    """One link's sender counters, reconnects and connection times."""
    s = lk.sender
    out: dict[str, Any] = {} if s is None else {**s.sent, "coalesced": s.coalesced, "dropped": s.dropped,
                                                 "pending": s.pending(), "errors": list(s.errors)}
    out.update(reconnects=lk.reconnects, attempts=lk.attempts, t_open=lk.t_open, t_connected=lk.t_connected)
    return out


def default_cache_dir() -> Path:
    """Per-user TOC cache (keyed by TOC CRC, shared by every drone with the same firmware)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cfflock" / "toc"


def log_block_bytes(types: list[str]) -> int:
    """Payload bytes of a log block whose variables have these cflib ctype names."""
    return sum(_TYPE_SIZE[t] for t in types)


def period_ms(rate_hz: float) -> int:
    """cflib's log period has 10 ms resolution (10..2540 ms): the nearest legal period for a rate."""
    return int(min(2540, max(10, round(1000.0 / rate_hz / 10.0) * 10)))


def first_line(msg: str) -> str:
    lines = [s.strip() for s in str(msg).splitlines() if s.strip()]
    return lines[0] if lines else str(msg)


def explain_failure(uri: str, msg: str) -> str:
    """cflib's connection_failed text, cut to the line a user needs."""
    text = str(msg)
    if "Cannot find a Crazyradio Dongle" in text:
        m = re.match(r"radio://([^/]+)/", uri)
        return f"Crazyradio {m.group(1) if m else '?'} not found (is the dongle plugged in?)"
    m = re.search(r"Cannot find radio with serial (\S+)", text)
    if m:
        return (f"Crazyradio with serial {m.group(1)} not found (plugged in? radio://<serial>/... names one dongle "
                "wherever it is plugged; radio://N counts dongles in USB enumeration order)")
    if "refused" in text.lower():
        return "connection refused (nothing listening at that address?)"
    return first_line(text)


@dataclass
class Link:
    """One drone's link; `state` and `detail` change only under `lock` (cflib's threads and the caller's)."""

    index: int
    id: str
    uri: str
    cf: Any = None
    sender: Sender | None = None
    state: LinkState = LinkState.CLOSED
    detail: str = ""
    connected: bool = False
    fully: bool = False
    log_started: bool = False
    log_error: str = ""
    has_var: bool = False
    last_rx: float = -np.inf  # clock time of the last log packet
    protocol: int = -1
    silent: bool = False  # LOST by the freshness watchdog (the cflib link is still open)
    closing: bool = False
    blocks: list[Any] = field(default_factory=list)
    sp_seq: int = 0
    # unwrapping of the 24-bit ms drone timestamp (touched only by poll())
    ts_last: int = -1
    ts_wrap: int = 0
    pm_state: int | None = None
    var: tuple[float, float, float] | None = None
    var_arr: np.ndarray | None = None
    var_arr_src: tuple[float, float, float] | None = None
    t_var: float = -np.inf
    loco_mode: int | None = None  # the running Loco mode as last logged
    hl_reply: tuple[int, int, float] | None = None  # the HL commander's last answer (command, result, time)
    # reopening a LOST link (cfflock.radio.reconnect)
    reconnecting: bool = False  # an attempt is under way
    attempts: int = 0
    attempt_t0: float = -np.inf
    attempt_error: str = ""
    next_try: float = -np.inf
    reconnects: int = 0  # attempts that brought the link back UP
    lost_detail: str = ""  # why the link was lost, while reconnect attempts fail
    t_up: float = -np.inf  # clock time the link last came UP
    t_open: float = -np.inf  # monotonic time open_link was called (the cold-cache order)
    t_connected: float = -np.inf  # monotonic time cflib's `connected` fired
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    # ------------------------------------------------------------------ cflib callbacks (cflib threads)
    def on_fully(self) -> None:
        self.fully = True

    def on_failed(self, msg: str) -> None:
        with self.lock:
            if self.state in (LinkState.CONNECTING, LinkState.UP):
                self.state, self.detail = LinkState.FAILED, f"{self.id} {self.uri}: {explain_failure(self.uri, msg)}"
            elif self.state is LinkState.LOST and self.reconnecting:
                self.attempt_error = explain_failure(self.uri, msg)

    def on_lost(self, msg: str) -> None:
        with self.lock:
            if self.closing:
                return
            if self.state is LinkState.CONNECTING:
                self.state = LinkState.FAILED
                self.detail = f"{self.id} {self.uri}: lost while connecting: {first_line(msg)}"
            elif self.state is LinkState.LOST and self.reconnecting:
                self.attempt_error = first_line(msg)
            elif self.state in (LinkState.UP, LinkState.LOST):
                self.state, self.silent = LinkState.LOST, False
                self.detail = f"{self.id} {self.uri}: connection lost: {first_line(msg)}"

    def on_disconnected(self) -> None:
        with self.lock:
            if self.closing:
                self.state, self.detail = LinkState.CLOSED, ""
            elif self.state is LinkState.UP:  # connection_lost follows with the reason
                self.state, self.silent, self.detail = LinkState.LOST, False, f"{self.id} {self.uri}: disconnected"

    def begin_reconnect(self) -> None:
        """Forget the lost connection's progress; the state stays LOST until the new one is up."""
        with self.lock:
            self.reconnecting, self.attempt_error = True, ""
            self.connected = self.fully = self.log_started = False
            self.log_error, self.blocks, self.has_var = "", [], False

    # ------------------------------------------------------------------ the caller's side
    def reset(self) -> None:
        """Forget the previous connection before opening a new one."""
        self.state, self.detail, self.closing = LinkState.CONNECTING, "", False
        self.connected = self.fully = self.log_started = self.silent = False
        self.log_error, self.blocks, self.has_var = "", [], False
        self.var = self.var_arr = self.var_arr_src = None
        self.loco_mode = None

    def fail(self, why: str) -> None:
        """FAILED with a reason, and closed off the caller's thread."""
        with self.lock:
            self.state, self.detail, self.closing = LinkState.FAILED, f"{self.id} {self.uri}: {why}", True
        self.close_async()

    def close_async(self) -> threading.Thread:
        """Flush the sender (up to 2.5 s), then cflib's close_link(), on a thread of its own."""
        cf, sender = self.cf, self.sender

        def run() -> None:
            if sender is not None:
                sender.stop(2.5)
            try:
                if cf is not None:
                    cf.close_link()
            except Exception:  # noqa: BLE001 - closing a half-open link may fail; it is closed either way
                pass

        th = threading.Thread(target=run, name=f"cfflock-close-{self.id}", daemon=True)
        th.start()
        return th


def setup_logs(lk: Link, log_period_ms: int, var_period_ms: int,
               on_log: Callable[[int, int, dict[str, float]], None],
               on_var: Callable[[int, dict[str, float]], None]) -> None:
    """Create the log blocks once per connection; missing required variables fail the link.

    The main block carries MAIN_VARS that the TOC has (shedding extras past LOG_MAX_BYTES); the variance
    block (VAR_VARS, and the running `loco.mode` where the TOC has it) only if the TOC has all three.
    Errors land in `lk.log_error`, which `open()` reports.
    """
    from cflib.crazyflie.log import LogConfig

    cf = lk.cf
    toc = cf.log.toc

    def ctype(name: str) -> str | None:
        el = toc.get_element_by_complete_name(name)
        return None if el is None else el.ctype

    missing = [v for v in REQUIRED_VARS if ctype(v) is None]
    if missing:
        lk.log_error = f"log TOC lacks {', '.join(missing)} (no state estimator?)"
        return
    names = [v for v in MAIN_VARS if ctype(v) is not None]
    size = log_block_bytes([ctype(v) for v in names])
    while size > LOG_MAX_BYTES and names[-1] not in REQUIRED_VARS:  # unusual firmware types: shed extras
        names.pop()
        size = log_block_bytes([ctype(v) for v in names])
    i = lk.index
    main = LogConfig(name="cfflock", period_in_ms=log_period_ms)
    for v in names:
        main.add_variable(v)
    # an abandoned connection (cfflock.radio.reconnect) may still deliver a packet: only the current one counts
    main.data_received_cb.add_callback(lambda ts, data, lc: lk.cf is cf and on_log(i, ts, data))
    main.error_cb.add_callback(lambda lc, msg: setattr(lk, "log_error", f"log block error: {msg}"))
    try:
        cf.log.add_config(main)
        main.start()
    except (KeyError, AttributeError) as exc:
        lk.log_error = f"log block rejected: {exc}"
        return
    lk.blocks = [main]
    if all(ctype(v) is not None for v in VAR_VARS):
        var = LogConfig(name="cfflock-var", period_in_ms=var_period_ms)
        for v in VAR_VARS:
            var.add_variable(v)
        if ctype(LOCO_LOG) is not None:
            var.add_variable(LOCO_LOG)
        var.data_received_cb.add_callback(lambda ts, data, lc: lk.cf is cf and on_var(i, data))
        try:
            cf.log.add_config(var)
            var.start()
            lk.has_var = True
            lk.blocks.append(var)
        except (KeyError, AttributeError) as exc:
            lk.log_error = f"variance block rejected: {exc}"
