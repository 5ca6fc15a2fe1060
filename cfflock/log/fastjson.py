"""The per-tick ``/fleet`` and ``/estimates`` messages as JSON bytes in one compiled pass over the loop's arrays.

Why: built with numpy and encoded by orjson, these two messages were most of the recorder's cost in a simulation:
inside a flight, where caches are cold, each small numpy call costs 1-2 µs, and building, rounding and encoding
the columns took two dozen of them (~80 µs a tick at 9 drones). Here one numba kernel per message reads the
loop's arrays, rounds each value exactly as ``np.round`` does (x · 10^d, rint, / 10^d) and writes its decimal
text and the separators between the columns; Python adds the head and the strings. The text of a rounded value
parses back to that value (both are the double nearest to k / 10^d), so the bytes decode to what
``encode_json(fleet_payload(...))`` gives (tests/test_log_schema.py checks it over random, non-finite and extreme
values); non-finite values are ``null``. A value too large for the integer formatting (|x · 10^d| >= 2^53), or
arrays of another dtype, make it fall back to the numpy and orjson way for that message.

Only the writing side imports this module (``cfflock.flight.observers``, before a flight: the kernels are compiled
with explicit signatures and cached on disk, never mid-flight); the reader does not need numba.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson
from numba import njit

from cfflock.log.fleet import estimates_payload, fleet_payload
from cfflock.log.foxglove import Scene, time_msg
from cfflock.log.schema import encode_json

_MAX = 2.0**53


@njit(cache=True, nogil=True)
def _num(out, pos, x, d, digits):  # pragma: no cover - compiled
    """Write x rounded to d decimals (d = 0: an integer) at out[pos:]; the new pos, or -1 when too large."""
    if not np.isfinite(x):
        out[pos] = 110  # null
        out[pos + 1] = 117
        out[pos + 2] = 108
        out[pos + 3] = 108
        return pos + 4
    y = np.rint(x * 10.0 ** d)
    if abs(y) >= _MAX:
        return -1
    k = np.int64(y)
    if k < 0:
        out[pos] = 45  # -
        pos += 1
        k = -k
    nd = 0  # the digits of k, least significant first, at least d + 1 of them
    while k > 0 or nd <= d:
        digits[nd] = 48 + k % 10
        k //= 10
        nd += 1
    for i in range(nd - 1, d - 1, -1):  # the integer part
        out[pos] = digits[i]
        pos += 1
    if d > 0:
        out[pos] = 46  # .
        pos += 1
        last = 0
        while last < d - 1 and digits[last] == 48:  # trailing zeros go, one digit stays
            last += 1
        for i in range(d - 1, last - 1, -1):
            out[pos] = digits[i]
            pos += 1
    return pos


@njit(cache=True, nogil=True)
def _row(out, pos, col, d, sep, s0, s1, digits):  # pragma: no cover - compiled
    """One column as comma-separated numbers, then the separator sep[s0:s1]; the new pos or -1."""
    for i in range(col.shape[0]):
        if i:
            out[pos] = 44  # ,
            pos += 1
        pos = _num(out, pos, col[i], d, digits)
        if pos < 0:
            return -1
    for i in range(s0, s1):
        out[pos] = sep[i]
        pos += 1
    return pos


_F2, _F1, _U1, _I1 = "float64[:, :]", "float64[:]", "uint8[::1]", "int64[::1]"


@njit(f"int64({_F2}, {_F2}, {_F2}, {_F2}, boolean, {_F1}, {_F1}, float64, {_F1}, {_U1}, {_I1}, {_U1}, "
      "float64[:, ::1])", cache=True, nogil=True)
def fleet_text(est, truth, sent, raw, has_truth, speed, vbat, t_now, est_t, sep, sep_ends, out,
               keep):  # pragma: no cover - compiled
    """The columns of /fleet from est, truth (if has_truth), sent, raw (n, 3), speed, vbat and the ages
    t_now - est_t (n,), each followed by its separator (sep[sep_ends[r-1]:sep_ends[r]]); keep[0] and keep[1] get
    the rounded battery and ages. Returns the bytes written or -1."""
    digits = np.empty(24, np.uint8)
    n = vbat.shape[0]
    age = np.empty(n)
    for i in range(n):
        age[i] = t_now - est_t[i]
        keep[0, i] = np.rint(vbat[i] * 1e3) / 1e3 if np.isfinite(vbat[i]) else vbat[i]
        keep[1, i] = np.rint(age[i] * 1e4) / 1e4 if np.isfinite(age[i]) else age[i]
    pos, r = 0, 0
    for k in range(4):
        if k == 1 and not has_truth:
            continue
        a = est if k == 0 else truth if k == 1 else sent if k == 2 else raw
        for c in range(3):
            pos = _row(out, pos, a[:, c], 4, sep, sep_ends[r - 1] if r else 0, sep_ends[r], digits)
            if pos < 0:
                return -1
            r += 1
    pos = _row(out, pos, speed, 3, sep, sep_ends[r - 1], sep_ends[r], digits)
    if pos >= 0:
        pos = _row(out, pos, vbat, 3, sep, sep_ends[r], sep_ends[r + 1], digits)
    if pos >= 0:
        pos = _row(out, pos, age, 4, sep, sep_ends[r + 1], sep_ends[r + 2], digits)
    return pos


@njit(f"int64(int64[:], {_F1}, float64, {_F1}, {_F2}, {_F1}, int64[:], {_U1}, {_I1}, {_U1}, float64[:, ::1])",
      cache=True, nogil=True)
def estimates_text(index, t_recv, t_start, t_drone, pos_, vbat, supervisor, sep, sep_ends, out,
                   keep):  # pragma: no cover - compiled
    """The columns of /estimates: index, t_recv - t_start, t_drone, pos x/y/z, vbat, supervisor, each followed
    by its separator; keep[0] and keep[1] get the drones and the rounded receive times. Returns bytes or -1."""
    digits = np.empty(24, np.uint8)
    m = index.shape[0]
    tr = np.empty(m)
    idx = np.empty(m)
    sup = np.empty(m)
    for i in range(m):
        tr[i] = t_recv[i] - t_start
        idx[i] = index[i]
        sup[i] = supervisor[i]
        keep[0, i] = index[i]
        keep[1, i] = np.rint(tr[i] * 1e4) / 1e4 if np.isfinite(tr[i]) else tr[i]
    pos = _row(out, 0, idx, 0, sep, 0, sep_ends[0], digits)
    if pos >= 0:
        pos = _row(out, pos, tr, 4, sep, sep_ends[0], sep_ends[1], digits)
    if pos >= 0:
        pos = _row(out, pos, t_drone, 4, sep, sep_ends[1], sep_ends[2], digits)
    for c in range(3):
        if pos >= 0:
            pos = _row(out, pos, pos_[:, c], 4, sep, sep_ends[2 + c], sep_ends[3 + c], digits)
    if pos >= 0:
        pos = _row(out, pos, vbat, 3, sep, sep_ends[5], sep_ends[6], digits)
    if pos >= 0:
        pos = _row(out, pos, sup, 0, sep, sep_ends[6], sep_ends[7], digits)
    return pos


@njit("int64(float64[:, ::1], float64[:, ::1], uint8[::1], int64[::1], uint8[::1], int64[::1])", cache=True,
      nogil=True)
def scene_text(pos, sp, tpl, ends, out, sizes):  # pragma: no cover - compiled
    """The drones' spheres, then the set-point segments' points, of a scene at out[0:sizes[0]] and
    out[sizes[0]:sizes[1]]: a sphere per finite row of pos, a point pair per row finite in pos and sp (n rows of
    sp at most), values to the millimetre (``foxglove._rows``). tpl[ends[k-1]:ends[k]] are the 8 pieces of text
    around the numbers (sphere: 4, point: 4). Returns 0, or -1 when a value is too large to format."""
    digits = np.empty(24, np.uint8)
    pos_ = 0
    for part in range(2):
        first = True
        for i in range(pos.shape[0] if part == 0 else min(pos.shape[0], sp.shape[0])):
            good = np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]) and np.isfinite(pos[i, 2])
            if part == 1:
                good = good and np.isfinite(sp[i, 0]) and np.isfinite(sp[i, 1]) and np.isfinite(sp[i, 2])
            if not good:
                continue
            for a in range(1 + part):  # a sphere: the drone; a segment: the drone, then its set-point
                if not first:
                    out[pos_] = 44  # ,
                    pos_ += 1
                first = False
                row = pos if a == 0 else sp
                for c in range(4):
                    k = 4 * part + c
                    for j in range(ends[k - 1] if k else 0, ends[k]):
                        out[pos_] = tpl[j]
                        pos_ += 1
                    if c < 3:
                        pos_ = _num(out, pos_, row[i, c], 3, digits)
                        if pos_ < 0:
                            return -1
        sizes[part] = pos_
    return 0


def _seps(*parts: bytes) -> tuple[np.ndarray, np.ndarray]:
    return np.frombuffer(b"".join(parts), np.uint8).copy(), np.cumsum([len(p) for p in parts]).astype(np.int64)


_XYZ = (b'],"y":[', b'],"z":[')
_FLEET_SEPS = {
    True: _seps(*_XYZ, b']},"truth":{"x":[', *_XYZ, b']},"sent":{"x":[', *_XYZ, b']},"raw":{"x":[', *_XYZ,
                b']},"speed":[', b'],"vbat":[', b'],"age_s":[', b'],"state":'),
    False: _seps(*_XYZ, b']},"truth":null,"sent":{"x":[', *_XYZ, b']},"raw":{"x":[', *_XYZ, b']},"speed":[',
                 b'],"vbat":[', b'],"age_s":[', b'],"state":')}
_EST_SEPS = _seps(b'],"t_recv":[', b'],"t_drone":[', b'],"pos":{"x":[', *_XYZ, b']},"vbat":[', b'],"supervisor":[',
                  b"]}")


class FleetEncoder:
    """Bytes of ``/fleet`` and ``/estimates`` for one mission's drones, plus the small payload the recorder's
    per-drone figures need (``cfflock.log.fleet.FleetStats``: the rounded battery, ages and states; the packets'
    drones and receive times)."""

    def __init__(self, ids: list[str]) -> None:
        self.ids = list(ids)
        self._head = b',"ids":' + orjson.dumps(self.ids) + b',"est":{"x":['
        self._state: tuple | None = None
        self._state_json = b""
        self._link: tuple | None = None
        self._link_json = b""
        self._out = np.empty(0, np.uint8)

    def _buffer(self, values: int) -> np.ndarray:
        if len(self._out) < values * 24 + 512:
            self._out = np.empty(values * 24 + 512, np.uint8)
        return self._out

    def fleet(self, t: float, est: np.ndarray, truth: np.ndarray | None, sent: np.ndarray, raw: np.ndarray,
              speed: np.ndarray, vbat: np.ndarray, t_now: float, est_t: np.ndarray, state: tuple, link: list,
              member: np.ndarray) -> tuple[dict[str, Any], bytes]:
        """(the payload for the figures, the message bytes) of one tick; ages are t_now - est_t (see
        ``fleet_payload``)."""
        n = len(est)
        keep = np.empty((2, n))  # fresh: the figures keep these rows
        sep, ends = _FLEET_SEPS[truth is not None]
        out = self._buffer(15 * n)
        try:
            size = fleet_text(est, est if truth is None else truth, sent, raw, truth is not None, speed, vbat, t_now,
                              est_t, sep, ends, out, keep)
        except TypeError:  # arrays of another dtype: the general way
            size = -1
        if size < 0:
            p = fleet_payload(t, self.ids, est, truth, sent, raw, speed, vbat, t_now - est_t, state, link, member)
            return p, encode_json(p)
        state = tuple(state)
        if state != self._state:
            self._state, self._state_json = state, orjson.dumps(list(state))
        links = tuple(link)
        if links != self._link:
            self._link, self._link_json = links, encode_json(list(links))
        data = b"".join((b'{"t":', orjson.dumps(round(t, 4)), self._head, out[:size].tobytes(), self._state_json,
                         b',"link":', self._link_json, b',"member":',
                         orjson.dumps(member, option=orjson.OPT_SERIALIZE_NUMPY), b"}"))
        return {"ids": self.ids, "vbat": keep[0], "age_s": keep[1], "state": state}, data

    def estimates(self, t: float, index: np.ndarray, t_recv: np.ndarray, t_start: float, t_drone: np.ndarray,
                  pos: np.ndarray, vbat: np.ndarray, supervisor: np.ndarray) -> tuple[dict[str, Any], bytes]:
        """(the payload for the figures, the message bytes) of one tick's packets, receive times in mission time
        (t_recv - t_start; see ``estimates_payload``)."""
        m = len(index)
        keep = np.empty((2, m))
        sep, ends = _EST_SEPS
        out = self._buffer(8 * m)
        try:
            size = estimates_text(index, t_recv, t_start, t_drone, pos, vbat, supervisor, sep, ends, out, keep)
        except TypeError:
            size = -1
        if size < 0:
            p = estimates_payload(t, index, t_recv - t_start, t_drone, pos, vbat, supervisor)
            return p, encode_json(p)
        data = b"".join((b'{"t":', orjson.dumps(round(t, 4)), b',"index":[', out[:size].tobytes()))
        return {"index": keep[0], "t_recv": keep[1]}, data


class SceneEncoder:
    """The bytes of ``Scene.update``. The static entities (obstacles, fence: most of a small flock's scene) are
    encoded once, only their timestamp is put in front of them each time; without labels (above
    ``foxglove.LABEL_MAX`` drones) the drones' spheres and set-point segments are written by ``scene_text``: as
    dicts encoded by orjson they were most of the recorder's main-thread cost at 100 drones (0.54 ms a scene,
    now 0.13 ms; docs/logging.md)."""

    _HEAD = b'{"timestamp":null'
    _X, _Y, _Z = 111.25, 222.25, 333.25  # stand-ins that cut the templates: no other number of a scene is these

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self._static = [self._tail(e) for e in scene.static]
        ts = time_msg(0)
        one = np.array([[self._X, self._Y, self._Z]])
        drones, setpoints, _ = scene.moving(ts, one, None, one)
        sphere = orjson.dumps(drones["spheres"][0])
        point = orjson.dumps(setpoints["lines"][0]["points"][0])
        pieces = [*self._cut(sphere), *self._cut(point)]
        self._tpl, self._ends = _seps(*pieces)
        self._row_bytes = (len(b"".join(pieces[:4])) + 3 * 24 + 1, len(b"".join(pieces[4:])) + 3 * 24 + 1)
        self._drones = self._tail(drones).split(b'"spheres":[' + sphere + b"]")
        self._lines = self._tail(setpoints).split(b'"points":[' + point + b"," + point + b"]")
        self._no_lines = self._tail(scene.moving(ts, one, None, None)[1])
        assert len(self._drones) == 2 and len(self._lines) == 2
        self._out = np.empty(0, np.uint8)
        self._sizes = np.zeros(2, np.int64)

    def _tail(self, entity: dict) -> bytes:
        b = orjson.dumps({**entity, "timestamp": None})
        assert b.startswith(self._HEAD)  # "timestamp" is an entity's first key
        return b[len(self._HEAD):]

    def _cut(self, b: bytes) -> list[bytes]:
        """The text of b around the stand-ins x, y, z: 4 pieces."""
        out = []
        for v in (self._X, self._Y, self._Z):
            head, b = b.split(orjson.dumps(v), 1)
            out.append(head)
        return [*out, b]

    def encode(self, t_ns: int, positions, target=None, setpoints=None) -> bytes:
        ts = time_msg(t_ns)
        head = b'{"timestamp":' + orjson.dumps(ts)
        moving = None if self.scene.labels else self._moving(head, positions, setpoints)
        if moving is None:
            drones, setpoints_, target_ = self.scene.moving(ts, positions, target, setpoints)
            moving = orjson.dumps(drones) + b"," + orjson.dumps(setpoints_)
        else:
            target_ = self.scene.moving(ts, np.zeros((0, 3)), target, None)[2]
        return b"".join((b'{"deletions":[],"entities":[', moving, b",", *(head + rest + b"," for rest in self._static),
                         orjson.dumps(target_), b"]}"))

    def _moving(self, head: bytes, positions, setpoints) -> bytes | None:
        """The drones and set-points entities, compiled (None: the general way)."""
        try:
            pos = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 3)
            sp = (np.zeros((0, 3)) if setpoints is None
                  else np.ascontiguousarray(setpoints, dtype=np.float64).reshape(-1, 3))
        except (TypeError, ValueError):
            return None
        need = self._row_bytes[0] * len(pos) + 2 * self._row_bytes[1] * min(len(pos), len(sp))
        if len(self._out) < need:
            self._out = np.empty(need, np.uint8)
        if scene_text(pos, sp, self._tpl, self._ends, self._out, self._sizes) < 0:
            return None
        a, b = int(self._sizes[0]), int(self._sizes[1])
        spheres, points = self._out[:a].tobytes(), self._out[a:b].tobytes()
        drones = head + self._drones[0] + b'"spheres":[' + spheres + b"]" + self._drones[1]
        lines = (head + self._lines[0] + b'"points":[' + points + b"]" + self._lines[1] if points
                 else head + self._no_lines)
        return drones + b"," + lines


__all__ = ["FleetEncoder", "SceneEncoder", "estimates_text", "fleet_text", "scene_text"]
