"""Foxglove schema documents and builders: strict validity, every required field present."""

from __future__ import annotations

import jsonschema
import numpy as np
import pytest

from cfflock.log import foxglove as fx


def _validator(schema):
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _walk_objects(schema, path="$"):
    if isinstance(schema, dict):
        if schema.get("type") == "object" and "properties" in schema:
            yield path, schema
        for k, v in schema.items():
            yield from _walk_objects(v, f"{path}.{k}")
    elif isinstance(schema, list):
        for i, v in enumerate(schema):
            yield from _walk_objects(v, f"{path}[{i}]")


@pytest.mark.parametrize("name", sorted(fx.FOXGLOVE_SCHEMAS))
def test_schema_documents_are_strict_objects(name):
    s = fx.FOXGLOVE_SCHEMAS[name]
    assert s["title"] == name and s["type"] == "object"
    _validator(s)
    for path, obj in _walk_objects(s):
        assert sorted(obj["required"]) == sorted(obj["properties"]), path  # Foxglove marks all required


def test_scene_entity_fields_match_foxglove():
    ent = fx.SCENE_UPDATE_SCHEMA["properties"]["entities"]["items"]
    assert ent["title"] == "foxglove.SceneEntity"
    assert set(ent["properties"]) == {"timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
                                      "arrows", "cubes", "spheres", "cylinders", "lines", "triangles",
                                      "texts", "models"}
    assert set(ent["properties"]["cylinders"]["items"]["properties"]) == {
        "pose", "size", "bottom_scale", "top_scale", "color"}
    assert set(ent["properties"]["arrows"]["items"]["properties"]) == {
        "pose", "shaft_length", "shaft_diameter", "head_length", "head_diameter", "color"}
    assert set(fx.LOG_SCHEMA["properties"]) == {"timestamp", "level", "message", "name", "file", "line"}
    tf = fx.FRAME_TRANSFORMS_SCHEMA["properties"]["transforms"]["items"]
    assert set(tf["properties"]) == {"timestamp", "parent_frame_id", "child_frame_id", "translation",
                                     "rotation"}


def _rotate(q, v):
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    u = np.array([x, y, z])
    return 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)


def test_scene_update_complete_and_valid():
    rng = np.random.default_rng(1)
    pos = rng.uniform(-1, 1, (9, 3))
    sp = pos + rng.normal(0, 0.3, (9, 3))
    sp[4] = -pos[4] * 0 + pos[4] + np.array([-1.0, 0, 0])  # exactly opposite to +x
    names = [f"cf{i}" for i in range(9)]
    msg = fx.scene_update(1_700_000_000_999_999_999, pos, names, np.array([[0, 0, 0.2], [1, 1, 0.1]]),
                          [-2, -2, 0], [2, 2, 2], np.array([0, 0, 1.0]), sp)
    _validator(fx.SCENE_UPDATE_SCHEMA).validate(msg)
    ids = [e["id"] for e in msg["entities"]]
    assert ids.count("obstacles") == 1 and "fence" in ids and "target" in ids
    assert sum(i.startswith("drone/") for i in ids) == 9 and sum(i.startswith("setpoint/") for i in ids) == 9
    ts = msg["entities"][0]["timestamp"]
    assert ts == {"sec": 1_700_000_000, "nsec": 999_999_999}
    obs = next(e for e in msg["entities"] if e["id"] == "obstacles")["cylinders"]
    assert obs[0]["size"] == {"x": 0.4, "y": 0.4, "z": 4.0} and obs[0]["pose"]["position"]["z"] == 2.0
    fence = next(e for e in msg["entities"] if e["id"] == "fence")
    assert len(fence["lines"][0]["points"]) == 24
    assert fence["cubes"][0]["size"] == {"x": 4.0, "y": 4.0, "z": 2.0}
    for i, name in enumerate(names):  # arrows point from the drone to its set-point
        a = next(e for e in msg["entities"] if e["id"] == f"setpoint/{name}")["arrows"][0]
        d = sp[i] - pos[i]
        length = a["shaft_length"] + a["head_length"]
        tip = _rotate(a["pose"]["orientation"], np.array([1.0, 0, 0])) * length
        np.testing.assert_allclose(tip, d, atol=1e-9)


def test_scene_update_without_target_or_setpoints_and_nan_drone():
    pos = np.array([[0, 0, 1.0], [np.nan, 0, 0]])
    msg = fx.scene_update(5, pos, ["a", "b"], np.zeros((0, 3)), [-1, -1, 0], [1, 1, 1], None, None)
    _validator(fx.SCENE_UPDATE_SCHEMA).validate(msg)
    ids = [e["id"] for e in msg["entities"]]
    assert "drone/b" not in ids and not any(i.startswith("setpoint/") for i in ids)
    assert next(e for e in msg["entities"] if e["id"] == "target")["spheres"] == []


def test_frame_transforms_and_log():
    ft = fx.frame_transforms(2_500_000_000, np.array([[1, 2, 3.0]]), ["cf1"])
    _validator(fx.FRAME_TRANSFORMS_SCHEMA).validate(ft)
    assert ft["transforms"][0]["translation"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert ft["transforms"][0]["timestamp"] == {"sec": 2, "nsec": 500_000_000}
    for level, want in (("warning", 3), ("info", 2), (4, 4), (99, 0)):
        lg = fx.log_message(7, level, "hello", "cfflock")
        _validator(fx.LOG_SCHEMA).validate(lg)
        assert lg["level"] == want
