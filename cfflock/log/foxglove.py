"""Foxglove JSON schemas and message builders for the 3D scene, transforms and logs.

The schema documents follow Foxglove's published JSON schemas (``@foxglove/schemas/jsonschema``)
field for field, including their habit of marking every field required, so files written with them
pass a strict check and Foxglove recognises the types by name. The builders always emit complete
objects (every required field, empty arrays for unused primitive kinds).
"""

from __future__ import annotations

from typing import Any

import numpy as np

# ---------------------------------------------------------------------------------------------
# schema pieces (inlined like the official generated schemas; no $ref)


def _num(desc: str = "") -> dict:
    return {"type": "number", "description": desc} if desc else {"type": "number"}


def _obj(title: str, desc: str, props: dict[str, Any]) -> dict:
    return {
        "title": title,
        "description": desc,
        "type": "object",
        "properties": props,
        "required": list(props),
    }


def _time() -> dict:
    return _obj(
        "time",
        "Timestamp (seconds and nanoseconds since the Unix epoch)",
        {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
    )


def _duration() -> dict:
    return _obj(
        "duration",
        "Duration (seconds and nanoseconds)",
        {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
    )


def _vector3() -> dict:
    return _obj("foxglove.Vector3", "A vector in 3D space that represents a direction only",
                {"x": _num("x coordinate length"), "y": _num("y coordinate length"),
                 "z": _num("z coordinate length")})


def _point3() -> dict:
    return _obj("foxglove.Point3", "A point representing a position in 3D space",
                {"x": _num("x coordinate position"), "y": _num("y coordinate position"),
                 "z": _num("z coordinate position")})


def _quaternion() -> dict:
    return _obj("foxglove.Quaternion", "A quaternion representing a rotation in 3D space",
                {"x": _num("x value"), "y": _num("y value"), "z": _num("z value"), "w": _num("w value")})


def _color() -> dict:
    return _obj("foxglove.Color", "A color in RGBA format",
                {"r": _num("Red value between 0 and 1"), "g": _num("Green value between 0 and 1"),
                 "b": _num("Blue value between 0 and 1"), "a": _num("Alpha value between 0 and 1")})


def _pose() -> dict:
    return _obj("foxglove.Pose", "A position and orientation for an object or reference frame in 3D space",
                {"position": _vector3(), "orientation": _quaternion()})


def _enum(title: str, desc: str, values: list[tuple[str, int]]) -> dict:
    return {"title": title, "description": desc,
            "oneOf": [{"title": n, "const": v} for n, v in values]}


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


def _arrow() -> dict:
    return _obj("foxglove.ArrowPrimitive", "A primitive representing an arrow", {
        "pose": _pose(),
        "shaft_length": _num("Length of the arrow shaft"),
        "shaft_diameter": _num("Diameter of the arrow shaft"),
        "head_length": _num("Length of the arrow head"),
        "head_diameter": _num("Diameter of the arrow head"),
        "color": _color(),
    })


def _cube() -> dict:
    return _obj("foxglove.CubePrimitive", "A primitive representing a cube or rectangular prism",
                {"pose": _pose(), "size": _vector3(), "color": _color()})


def _sphere() -> dict:
    return _obj("foxglove.SpherePrimitive", "A primitive representing a sphere or ellipsoid",
                {"pose": _pose(), "size": _vector3(), "color": _color()})


def _cylinder() -> dict:
    return _obj("foxglove.CylinderPrimitive", (
        "A primitive representing a cylinder, elliptic cylinder, or truncated cone"), {
        "pose": _pose(),
        "size": _vector3(),
        "bottom_scale": _num("0-1, ratio of the diameter of the cylinder's bottom face"),
        "top_scale": _num("0-1, ratio of the diameter of the cylinder's top face"),
        "color": _color(),
    })


def _line() -> dict:
    return _obj("foxglove.LinePrimitive", "A primitive representing a series of points connected by lines", {
        "type": _enum("foxglove.LinePrimitive.Type", (
                      "An enumeration indicating how input points should be interpreted to create lines"),
                      [("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)]),
        "pose": _pose(),
        "thickness": _num("Line thickness"),
        "scale_invariant": {"type": "boolean"},
        "points": _array(_point3()),
        "color": _color(),
        "colors": _array(_color()),
        "indices": _array({"type": "integer", "minimum": 0}),
    })


def _triangles() -> dict:
    return _obj("foxglove.TriangleListPrimitive", (
        "A primitive representing a set of triangles or a surface tiled by triangles"), {
        "pose": _pose(),
        "points": _array(_point3()),
        "color": _color(),
        "colors": _array(_color()),
        "indices": _array({"type": "integer", "minimum": 0}),
    })


def _text() -> dict:
    return _obj("foxglove.TextPrimitive", "A primitive representing a text label", {
        "pose": _pose(),
        "billboard": {"type": "boolean"},
        "font_size": _num("Font size (height of one line of text)"),
        "scale_invariant": {"type": "boolean"},
        "color": _color(),
        "text": {"type": "string"},
    })


def _model() -> dict:
    return _obj("foxglove.ModelPrimitive", (
        "A primitive representing a 3D model file loaded from an external URL or embedded data"), {
        "pose": _pose(),
        "scale": _vector3(),
        "color": _color(),
        "override_color": {"type": "boolean"},
        "url": {"type": "string"},
        "media_type": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
    })


def _key_value() -> dict:
    return _obj("foxglove.KeyValuePair", "A key with its associated value",
                {"key": {"type": "string"}, "value": {"type": "string"}})


def _scene_entity() -> dict:
    return _obj("foxglove.SceneEntity", (
        "A visual element in a 3D scene. An entity may be composed of multiple primitives which all "
        "share the same frame of reference."), {
        "timestamp": _time(),
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _duration(),
        "frame_locked": {"type": "boolean"},
        "metadata": _array(_key_value()),
        "arrows": _array(_arrow()),
        "cubes": _array(_cube()),
        "spheres": _array(_sphere()),
        "cylinders": _array(_cylinder()),
        "lines": _array(_line()),
        "triangles": _array(_triangles()),
        "texts": _array(_text()),
        "models": _array(_model()),
    })


def _deletion() -> dict:
    return _obj("foxglove.SceneEntityDeletion", "Command to remove previously published entities", {
        "timestamp": _time(),
        "type": _enum("foxglove.SceneEntityDeletion.Type", (
                      "An enumeration indicating which entities should match a SceneEntityDeletion command"),
                      [("MATCHING_ID", 0), ("ALL", 1)]),
        "id": {"type": "string"},
    })


def _frame_transform() -> dict:
    return _obj("foxglove.FrameTransform", "A transform between two reference frames in 3D space", {
        "timestamp": _time(),
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _vector3(),
        "rotation": _quaternion(),
    })


def _root(title: str, desc: str, props: dict) -> dict:
    d = _obj(title, desc, props)
    d["$comment"] = "Written for cfflock after https://github.com/foxglove/schemas (jsonschema)"
    return d


SCENE_UPDATE_SCHEMA = _root("foxglove.SceneUpdate", "An update to the entities displayed in a 3D scene",
                            {"deletions": _array(_deletion()), "entities": _array(_scene_entity())})
FRAME_TRANSFORMS_SCHEMA = _root("foxglove.FrameTransforms", "An array of FrameTransform messages",
                                {"transforms": _array(_frame_transform())})
LOG_SCHEMA = _root("foxglove.Log", "A log message", {
    "timestamp": _time(),
    "level": _enum("foxglove.Log.Level", "Log level",
                   [("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)]),
    "message": {"type": "string"},
    "name": {"type": "string"},
    "file": {"type": "string"},
    "line": {"type": "integer", "minimum": 0},
})

#: schema name -> JSON schema document (schema encoding "jsonschema", message encoding "json")
FOXGLOVE_SCHEMAS: dict[str, dict] = {
    "foxglove.SceneUpdate": SCENE_UPDATE_SCHEMA,
    "foxglove.FrameTransforms": FRAME_TRANSFORMS_SCHEMA,
    "foxglove.Log": LOG_SCHEMA,
}

LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "fatal": 5}

# ---------------------------------------------------------------------------------------------
# builders


def time_msg(t_ns: int) -> dict:
    """Foxglove time {sec, nsec} from integer nanoseconds (nsec always in [0, 1e9))."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": max(sec, 0), "nsec": nsec}


_ZERO_DURATION = {"sec": 0, "nsec": 0}
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def _v3(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _pose_msg(p, q: dict | None = None) -> dict:
    return {"position": _v3(p), "orientation": dict(q or _IDENTITY)}


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(ts: dict, eid: str, frame_id: str = "world", **prims) -> dict:
    e = {"timestamp": ts, "frame_id": frame_id, "id": eid, "lifetime": dict(_ZERO_DURATION),
         "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": [],
         "cylinders": [], "lines": [], "triangles": [], "texts": [], "models": []}
    e.update(prims)
    return e


#: drone labels and per-drone /tf frames only up to this flock size: above it they are clutter in the 3D panel
#: and most of the scene's bytes (docs/logging.md, "Big flocks")
LABEL_MAX = 50
_DRONE_SIZE = {"x": 0.1, "y": 0.1, "z": 0.1}
_DRONE_COLOR = {"r": 0.1, "g": 0.5, "b": 1.0, "a": 1.0}
_LABEL_COLOR = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
_SETPOINT_COLOR = {"r": 1.0, "g": 0.6, "b": 0.0, "a": 1.0}


def _rows(a) -> tuple[list, np.ndarray]:
    """(n, 3) rounded to the millimetre (short JSON; the 3D view needs no more) as Python rows, and the mask of
    the all-finite ones."""
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    ok = np.isfinite(a).all(axis=1)
    return a.round(3).tolist(), ok


class Scene:
    """The ``/scene`` messages of one mission, one entity per kind whatever the flock size: ``drones`` (a sphere
    per drone, plus a label each when ``labels``, default: up to LABEL_MAX drones), ``setpoints`` (one LINE_LIST
    primitive: a segment from each drone to its set-point), ``obstacles`` (cylinders from z = 0 to z_top),
    ``fence`` (wireframe + translucent box) and ``target``. The static entities are built once; per drone a
    message costs a few small dicts and no numpy call. Drones or set-points that are not finite are left out."""

    def __init__(self, names, obstacles, fence_min, fence_max, z_top: float = 4.0, labels: bool | None = None):
        self.names = [str(n) for n in names]
        self.labels = len(self.names) <= LABEL_MAX if labels is None else labels
        obs = np.asarray(obstacles if obstacles is not None else np.zeros((0, 3)), dtype=float).reshape(-1, 3)
        cyl = [{"pose": _pose_msg((o[0], o[1], z_top / 2.0)), "size": _v3((2 * o[2], 2 * o[2], z_top)),
                "bottom_scale": 1.0, "top_scale": 1.0, "color": _rgba(0.8, 0.2, 0.2, 0.6)} for o in obs]
        lo = np.asarray(fence_min, dtype=float)
        hi = np.asarray(fence_max, dtype=float)
        corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
        pts = [_v3(corners[k]) for e in edges for k in e]
        self._static = [_entity(None, "obstacles", cylinders=cyl), _entity(
            None, "fence",
            lines=[{"type": 2, "pose": _pose_msg((0, 0, 0)), "thickness": 0.02, "scale_invariant": False,
                    "points": pts, "color": _rgba(1.0, 1.0, 0.0, 0.8), "colors": [], "indices": []}],
            cubes=[{"pose": _pose_msg((lo + hi) / 2.0), "size": _v3(hi - lo),
                    "color": _rgba(1.0, 1.0, 0.0, 0.05)}])]

    def update(self, t_ns: int, positions, target=None, setpoints=None) -> dict:
        """One complete foxglove.SceneUpdate at ``t_ns`` (shares the static entities' primitives: encode it,
        never mutate it)."""
        ts = time_msg(t_ns)
        drones, setpoints_, target_ = self.moving(ts, positions, target, setpoints)
        return {"deletions": [], "entities": [drones, setpoints_, *({**e, "timestamp": ts} for e in self._static),
                                              target_]}

    @property
    def static(self) -> list[dict]:
        """The entities that never move (obstacles, fence), their timestamps left to the caller."""
        return self._static

    def moving(self, ts: dict, positions, target=None, setpoints=None) -> tuple[dict, dict, dict]:
        """The entities that change: drones, set-points, target."""
        pos, ok = _rows(positions)
        spheres, texts, labels = [], [], self.labels
        for p, good, name in zip(pos, ok.tolist(), self.names, strict=False):
            if not good:
                continue
            spheres.append({"pose": {"position": {"x": p[0], "y": p[1], "z": p[2]}, "orientation": _IDENTITY},
                            "size": _DRONE_SIZE, "color": _DRONE_COLOR})
            if labels:
                texts.append({"pose": {"position": {"x": p[0], "y": p[1], "z": p[2] + 0.12},
                                       "orientation": _IDENTITY}, "billboard": True, "font_size": 14.0,
                              "scale_invariant": True, "color": _LABEL_COLOR, "text": name})
        seg: list[dict] = []
        if setpoints is not None:
            sp, sok = _rows(setpoints)
            for p, q, good in zip(pos, sp, (ok & sok[:len(ok)]).tolist(), strict=False):
                if good:
                    seg.append({"x": p[0], "y": p[1], "z": p[2]})
                    seg.append({"x": q[0], "y": q[1], "z": q[2]})
        tgt = []
        if target is not None and np.isfinite(np.asarray(target, dtype=float)).all():
            tgt = [{"pose": _pose_msg(np.asarray(target, dtype=float)), "size": _v3((0.15, 0.15, 0.15)),
                    "color": _rgba(0.1, 0.9, 0.2, 0.8)}]
        return (_entity(ts, "drones", spheres=spheres, texts=texts),
                _entity(ts, "setpoints", lines=[
                    {"type": 2, "pose": _pose_msg((0, 0, 0)), "thickness": 0.015, "scale_invariant": False,
                     "points": seg, "color": _SETPOINT_COLOR, "colors": [], "indices": []}] if seg else []),
                _entity(ts, "target", spheres=tgt))


def scene_update(t_ns: int, positions, names, obstacles, fence_min, fence_max, target=None,
                 setpoints=None, z_top: float = 4.0, labels: bool | None = None) -> dict:
    """One complete foxglove.SceneUpdate (:class:`Scene` for a single message)."""
    return Scene(names, obstacles, fence_min, fence_max, z_top, labels).update(t_ns, positions, target, setpoints)


def frame_transforms(t_ns: int, positions, names) -> dict:
    """foxglove.FrameTransforms world -> <name> per drone (lets the 3D panel follow a drone)."""
    ts = time_msg(t_ns)
    pos, ok = _rows(positions)
    return {"transforms": [{"timestamp": ts, "parent_frame_id": "world", "child_frame_id": str(name),
                            "translation": {"x": p[0], "y": p[1], "z": p[2]}, "rotation": _IDENTITY}
                           for p, good, name in zip(pos, ok.tolist(), names, strict=False) if good]}


def log_message(t_ns: int, level: int | str, text: str, name: str) -> dict:
    """foxglove.Log; level is 0..5 or a name ("info", "warning", ...)."""
    if isinstance(level, str):
        lv = LOG_LEVELS.get(level.lower(), 0)
    else:
        lv = int(level) if 0 <= int(level) <= 5 else 0
    return {"timestamp": time_msg(t_ns), "level": lv, "message": str(text), "name": str(name),
            "file": "", "line": 0}


__all__ = ["FOXGLOVE_SCHEMAS", "SCENE_UPDATE_SCHEMA", "FRAME_TRANSFORMS_SCHEMA", "LOG_SCHEMA", "LABEL_MAX",
           "Scene", "scene_update", "frame_transforms", "log_message", "time_msg"]
