"""A virtual Crazyradio: the USB dongle below cflib's radio driver, in front of the virtual fleet.

Why: the radio budget is a budget of *dongle transactions*, and what spends it is cflib's radio driver
itself (cflib/crtp/radiodriver.py): one `_SharedRadio` thread per dongle serves every link on it, each
link's driver thread sends a packet (a null packet when it has nothing to say) and waits for the ACK,
which carries the drone's next downlink packet, and polls again at once (the nRF always returns a byte in
the ACK, so the 10 ms relax after ten empty ACKs never happens). Without hardware, this stands in for
`cflib.drivers.crazyradio.Crazyradio` so cflib's driver, shared-radio thread, safelink and polling run
unchanged, and counts what they do. Used by `benchmarks/radio.py`; cflib itself is not changed.

Each transaction takes `transaction_s` (about 2 ms on a Crazyradio PA: one USB bulk write and one read,
~500 per second; a Crazyradio 2.0 does ~1300/s), during which the dongle serves nobody else. A transaction to
(channel, address) reaches the virtual drone mapped to it over UDP; what the drone sends waits in its
queue until the next transaction to it, as in the Crazyflie's radio TX queue.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

CR_PA_TRANSACTION_S = 0.002  # Crazyradio PA: ~500 transactions/s (Bitcraze, crazyflie-lib-python#258)
SAFELINK_ENABLE = (0xFF, 0x05, 0x01)  # cflib's probe; the nRF echoes it when it speaks safelink
NULL_HEADER = 0xF3  # port 15 channel 3: what an ACK carries when the drone has nothing queued
SAFELINK_BITS = 0x0C  # header bits 2-3: cflib's up/down counters
TX_QUEUE = 200  # the Crazyflie's CRTP TX queue (crtp.c): what does not fit is dropped, as log data is


@dataclass
class LinkCount:
    """What one (channel, address) link cost its dongle."""

    transactions: int = 0
    up_data: int = 0  # uplink packets that carried CRTP data (the rest were null polls)
    down_data: int = 0  # ACKs that carried a downlink packet


@dataclass
class DongleCount:
    transactions: int = 0
    busy_s: float = 0.0
    links: dict[tuple[int, bytes], LinkCount] = field(default_factory=dict)


class _Peer:
    """One virtual drone as the dongle reaches it: a UDP socket and its queue of downlink packets."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((host, port))
        self.sock.setblocking(False)
        self.queue: deque[bytes] = deque()

    def drain(self) -> None:
        while True:
            try:
                pkt = self.sock.recv(64)
                if len(self.queue) < TX_QUEUE:
                    self.queue.append(pkt)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # the drone is gone (ICMP refused): its ACKs stop, cflib counts the losses


class VirtualDongles:
    """The dongles of one process: `routes[(devid, channel, address bytes)] = udp port` of the drone."""

    def __init__(self, routes: dict[tuple[int, int, bytes], int], host: str = "127.0.0.1",
                 transaction_s: float = CR_PA_TRANSACTION_S) -> None:
        self.routes = routes
        self.host = host
        self.transaction_s = float(transaction_s)
        self.counts: dict[int, DongleCount] = {}
        self._peers: dict[tuple[int, int, bytes], _Peer] = {}
        self._lock = threading.Lock()

    def install(self) -> type:
        """Make cflib's radio driver open these dongles instead of USB ones (in this process, for good: cflib
        keeps each dongle's shared-radio thread). Returns the class it replaced."""
        import cflib.crtp.radiodriver as radiodriver

        dongles = self

        class Crazyradio(_VirtualCrazyradio):
            def __init__(self, device=None, devid: int = 0, serial=None) -> None:  # noqa: ANN001 - cflib's signature
                super().__init__(dongles, devid)

        old, radiodriver.Crazyradio = radiodriver.Crazyradio, Crazyradio
        return old

    def peer(self, devid: int, channel: int, address: bytes) -> _Peer | None:
        key = (devid, channel, address)
        with self._lock:
            if key not in self._peers and key in self.routes:
                self._peers[key] = _Peer(self.host, self.routes[key])
            return self._peers.get(key)

    def reset_counts(self) -> None:
        with self._lock:
            self.counts = {}


class _VirtualCrazyradio:
    """The part of cflib.drivers.crazyradio.Crazyradio that cflib's radio driver uses."""

    DR_250KPS, DR_1MPS, DR_2MPS = 0, 1, 2

    def __init__(self, dongles: VirtualDongles, devid: int) -> None:
        if not any(k[0] == devid for k in dongles.routes):
            raise Exception("Cannot find a Crazyradio Dongle")  # cflib's own message for a missing dongle
        self._d = dongles
        self.devid = devid
        self.version = 99.0
        self.channel, self.address, self.datarate, self.arc = 2, b"\xe7" * 5, 2, 3

    def set_channel(self, channel: int) -> None:
        self.channel = int(channel)

    def set_address(self, address) -> None:  # noqa: ANN001 - cflib passes a tuple or list of 5 ints
        self.address = bytes(address)

    def set_data_rate(self, datarate: int) -> None:
        self.datarate = int(datarate)

    def set_arc(self, arc: int) -> None:
        self.arc = int(arc)

    def set_power(self, power: int) -> None:
        pass

    def set_ard_bytes(self, nbytes: int) -> None:
        pass

    def set_cont_carrier(self, active: bool) -> None:
        pass

    def close(self) -> None:
        pass

    def send_packet(self, data):  # noqa: ANN001, ANN201 - cflib's signature and its _radio_ack
        """One transaction: the uplink packet out, the ACK (with the drone's next downlink packet) back."""
        from cflib.drivers.crazyradio import _radio_ack

        t0 = time.perf_counter()
        data = bytes(data)
        ack = _radio_ack()
        peer = self._d.peer(self.devid, self.channel, self.address)
        count = self._d.counts.setdefault(self.devid, DongleCount())
        link = count.links.setdefault((self.channel, self.address), LinkCount())
        count.transactions += 1
        link.transactions += 1
        if peer is not None:
            ack.ack = True
            if tuple(data) == SAFELINK_ENABLE:
                ack.data = data
            else:
                is_null = len(data) == 1 and (data[0] & ~SAFELINK_BITS & 0xFF) == NULL_HEADER
                if not is_null:
                    link.up_data += 1
                    try:
                        peer.sock.send(bytes([data[0] | SAFELINK_BITS]) + data[1:])
                    except OSError:
                        pass
                peer.drain()
                down_bit = data[0] & 0x04 if data else 0  # echo cflib's down counter: safelink stays in step
                if peer.queue:
                    pkt = peer.queue.popleft()
                    link.down_data += 1
                    ack.data = bytes([(pkt[0] & ~SAFELINK_BITS & 0xFF) | down_bit]) + pkt[1:]
                else:
                    ack.data = bytes([NULL_HEADER | down_bit])
        rest = self._d.transaction_s - (time.perf_counter() - t0)
        if rest > 0:
            time.sleep(rest)
        count.busy_s += time.perf_counter() - t0
        return ack
