"""Noticing lost links and reopening them: cflib notices a closed peer or 100 unanswered radio packets, but
never a silent peer, and never reopens; the firmware deletes its log blocks 1 s after the last packet.

Why a room of its own: this is a policy with timers (when a link counts as lost, how soon to retry, how long
one attempt may take) over the link's state machine in `cfflock.radio.cflib_link`; the adapter drives it from
`poll()`, so it needs no thread of its own and nothing here blocks.

* `watch`: a link that delivered no log packet for `SILENT_AFTER_S` is LOST ("silent"; the loop's own
  stale-estimate rule fires earlier, at safety.link_timeout_s); a send blocked longer than the driver ever
  blocks is a lost link: cflib's radio driver gives up after 2 s on its full out-queue (a 2 s send stall is
  a link loss), a UDP send never blocks except when cflib deadlocks on a send error (below).

* A link cflib reported lost (connection_lost: closed peer, or 100 unanswered radio packets) is retried at
  once and then every `RETRY_S`; while the peer is gone each attempt fails within ~0.1 s.
* A link the freshness watchdog declared silent is retried at once too: by then (1 s without a log packet)
  the firmware has deleted its log blocks (log.c), so the old connection would never deliver again.
* An attempt that is not up within `ATTEMPT_S` (a mute peer never answers cflib) is abandoned and retried.
* The old `Crazyflie` is abandoned, never closed: `close_link()` sends a zero-thrust set-point, which would
  stop the motors of a drone that is still flying. Its sender thread is replaced too: cflib 0.1.34 can
  deadlock it (`Crazyflie.send_packet` holds its send lock while the UDP driver's send error runs the
  link-error callback, whose `disconnected` handler joins the ping thread, which waits for that lock).
* The reopened link is UP as soon as its TOCs are in and its log blocks run again (parameter values keep
  arriving afterwards; nothing in flight needs them).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cfflock.radio.base import LinkState
from cfflock.radio.cflib_link import Link

RETRY_S = 0.1
ATTEMPT_S = 1.5
SILENT_AFTER_S = 1.0
SEND_STALL_S = 2.0
UDP_SEND_STALL_S = 0.25


def watch(links: list[Link], now: float, mono: float) -> None:
    """The freshness and send-stall watchdog (see the module docstring); `now` on the adapter's clock, `mono`
    on time.monotonic (the sender's busy stamp)."""
    for lk in links:
        busy = lk.sender.busy_since if lk.sender is not None else None
        stall = UDP_SEND_STALL_S if lk.uri.startswith("udp://") else SEND_STALL_S
        if lk.state is LinkState.UP and busy is not None and mono - busy > stall:
            with lk.lock:
                if lk.state is LinkState.UP:
                    lk.state, lk.silent = LinkState.LOST, False
                    lk.detail = f"{lk.id} {lk.uri}: a send blocked for {mono - busy:.1f} s: link lost"
        elif lk.state is LinkState.UP and now - lk.last_rx > SILENT_AFTER_S:
            with lk.lock:
                if lk.state is LinkState.UP:
                    lk.state, lk.silent = LinkState.LOST, True
        elif (lk.state is LinkState.LOST and lk.silent and not lk.reconnecting
              and now - lk.last_rx <= SILENT_AFTER_S):
            with lk.lock:  # data flows again: the link was only quiet
                if lk.state is LinkState.LOST and lk.silent:
                    lk.state, lk.silent = LinkState.UP, False


def abandon(cf: Any) -> None:
    """Stop a Crazyflie object's link and threads without close_link() (no zero-thrust set-point)."""
    if cf is None:
        return
    try:  # stop the ping thread without joining it: it may be the one stuck on the send lock (see above)
        cf.link_statistics.latency._stop_event.set()
    except AttributeError:  # another cflib: nothing to stop this way
        pass
    link, cf.link = cf.link, None
    try:
        if link is not None:
            link.close()
    except Exception:  # noqa: BLE001 - the driver is gone either way
        pass
    try:
        cf.incoming.stop()
    except Exception:  # noqa: BLE001
        pass


class Reconnector:
    """Retries every LOST link; `start(lk)` begins one attempt (the adapter wires a new Crazyflie)."""

    def __init__(self, start: Callable[[Link], None]) -> None:
        self._start = start

    def tick(self, links: list[Link], now: float) -> None:
        for lk in links:
            if lk.state is not LinkState.LOST or lk.closing:
                continue
            if not lk.reconnecting:
                if now >= lk.next_try:
                    if not lk.lost_detail:  # why it was lost, kept while the attempts fail
                        lk.lost_detail = lk.detail or f"{lk.id} {lk.uri}: silent"
                    lk.attempts += 1
                    lk.attempt_t0 = now
                    self._start(lk)
                continue
            if lk.connected and lk.blocks and lk.blocks[0].started and not lk.log_error:
                with lk.lock:
                    if lk.state is LinkState.LOST and lk.reconnecting and not lk.closing:
                        lk.state, lk.reconnecting, lk.silent, lk.detail = LinkState.UP, False, False, ""
                        lk.lost_detail = ""
                        lk.last_rx, lk.reconnects, lk.t_up = now, lk.reconnects + 1, now
            elif lk.attempt_error or lk.log_error or now - lk.attempt_t0 > ATTEMPT_S:
                why = lk.attempt_error or lk.log_error or f"no answer within {ATTEMPT_S:g} s"
                with lk.lock:
                    lk.reconnecting = False
                    lk.detail = f"{lk.lost_detail}; reconnect attempt {lk.attempts} failed ({why})"
                lk.next_try = now + RETRY_S
