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


def test_scene_update_complete_and_valid():
    rng = np.random.default_rng(1)
    pos = rng.uniform(-1, 1, (9, 3))
    sp = pos + rng.normal(0, 0.3, (9, 3))
    names = [f"cf{i}" for i in range(9)]
    msg = fx.scene_update(1_700_000_000_999_999_999, pos, names, np.array([[0, 0, 0.2], [1, 1, 0.1]]),
                          [-2, -2, 0], [2, 2, 2], np.array([0, 0, 1.0]), sp)
    _validator(fx.SCENE_UPDATE_SCHEMA).validate(msg)
    ents = {e["id"]: e for e in msg["entities"]}
    assert [e["id"] for e in msg["entities"]] == ["drones", "setpoints", "obstacles", "fence", "target"]
    assert all(e["timestamp"] == {"sec": 1_700_000_000, "nsec": 999_999_999} for e in msg["entities"])
    drones = ents["drones"]
    want = [{"x": x, "y": y, "z": z} for x, y, z in pos.round(3).tolist()]  # to the millimetre
    assert [s["pose"]["position"] for s in drones["spheres"]] == want
    assert [t["text"] for t in drones["texts"]] == names  # labels for a small flock
    assert drones["texts"][2]["pose"]["position"]["z"] == pytest.approx(pos[2, 2] + 0.12, abs=1e-3)
    (line,) = ents["setpoints"]["lines"]  # one LINE_LIST: drone i -> set-point i
    assert line["type"] == 2 and len(line["points"]) == 18
    for i in range(9):
        assert [line["points"][2 * i][k] for k in "xyz"] == pos[i].round(3).tolist()
        assert [line["points"][2 * i + 1][k] for k in "xyz"] == sp[i].round(3).tolist()
    obs = ents["obstacles"]["cylinders"]
    assert obs[0]["size"] == {"x": 0.4, "y": 0.4, "z": 4.0} and obs[0]["pose"]["position"]["z"] == 2.0
    assert len(ents["fence"]["lines"][0]["points"]) == 24
    assert ents["fence"]["cubes"][0]["size"] == {"x": 4.0, "y": 4.0, "z": 2.0}
    assert ents["target"]["spheres"][0]["pose"]["position"] == {"x": 0.0, "y": 0.0, "z": 1.0}


def test_scene_update_without_target_or_setpoints_and_nan_drone():
    pos = np.array([[0, 0, 1.0], [np.nan, 0, 0]])
    msg = fx.scene_update(5, pos, ["a", "b"], np.zeros((0, 3)), [-1, -1, 0], [1, 1, 1], None, None)
    _validator(fx.SCENE_UPDATE_SCHEMA).validate(msg)
    ents = {e["id"]: e for e in msg["entities"]}
    assert len(ents["drones"]["spheres"]) == 1 and [t["text"] for t in ents["drones"]["texts"]] == ["a"]
    assert ents["setpoints"]["lines"] == [] and ents["target"]["spheres"] == []
    sp = np.array([[0, 0, 2.0], [np.nan, 0, 0]])  # a NaN set-point or drone has no segment
    msg = fx.scene_update(5, pos, ["a", "b"], np.zeros((0, 3)), [-1, -1, 0], [1, 1, 1], None, sp)
    assert len(msg["entities"][1]["lines"][0]["points"]) == 2


def test_a_big_flock_is_one_entity_per_kind_without_labels():
    """1000 drones: still five entities; no labels (above LABEL_MAX); the bytes grow by one sphere and one
    segment per drone, so the scene stays O(n) with a small constant."""
    from cfflock.log.schema import encode_json

    rng = np.random.default_rng(2)
    sizes = {}
    for n in (100, 1000):
        pos = rng.uniform(-20, 20, (n, 3))
        msg = fx.Scene([f"cf{i:04d}" for i in range(n)], np.zeros((0, 3)), [-30, -30, 0], [30, 30, 5]).update(
            7, pos, None, pos + 0.1)
        assert [e["id"] for e in msg["entities"]] == ["drones", "setpoints", "obstacles", "fence", "target"]
        assert len(msg["entities"][0]["spheres"]) == n and msg["entities"][0]["texts"] == []
        sizes[n] = len(encode_json(msg))
    per_drone = (sizes[1000] - sizes[100]) / 900
    assert 100 < per_drone < 400, per_drone
    _validator(fx.SCENE_UPDATE_SCHEMA).validate(msg)


def test_frame_transforms_and_log():
    ft = fx.frame_transforms(2_500_000_000, np.array([[1, 2, 3.0]]), ["cf1"])
    _validator(fx.FRAME_TRANSFORMS_SCHEMA).validate(ft)
    assert ft["transforms"][0]["translation"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert ft["transforms"][0]["timestamp"] == {"sec": 2, "nsec": 500_000_000}
    for level, want in (("warning", 3), ("info", 2), (4, 4), (99, 0)):
        lg = fx.log_message(7, level, "hello", "cfflock")
        _validator(fx.LOG_SCHEMA).validate(lg)
        assert lg["level"] == want


def _panels(node):
    if isinstance(node, dict):
        if node.get("type") == "panel":
            yield node
        for v in node.values():
            yield from _panels(v)
    elif isinstance(node, list):
        for v in node:
            yield from _panels(v)


def _field(schema: dict, path: list[str]) -> dict:
    """The schema of a message path's field (``a.b[3]`` -> properties a, b, items)."""
    import re

    for part in path:
        name, index = re.fullmatch(r"(\w+)(\[\d+\])?", part).groups()
        schema = schema["properties"][name]
        if index:
            schema = schema["items"]
    return schema


def test_the_layout_file_is_the_scripts_and_names_logged_fields():
    import json
    import sys

    from conftest import ROOT

    from cfflock.log.schema import ALL_SCHEMAS, TOPIC_SCHEMAS

    sys.path.insert(0, str(ROOT / "scripts"))
    import foxglove_layout

    text = (ROOT / "docs" / "foxglove-layout.json").read_text()
    assert text == foxglove_layout.render(), "run python scripts/foxglove_layout.py"
    panels = list(_panels(json.loads(text)))
    kinds = [p["panelType"] for p in panels]
    assert kinds.count("ThreeDee") == 1 and kinds.count("Plot") == 4 and kinds.count("Log") == 1
    three_d = next(p for p in panels if p["panelType"] == "ThreeDee")
    assert three_d["config"]["followTf"] == "world" and "/scene" in three_d["config"]["topics"]
    assert next(p for p in panels if p["panelType"] == "Log")["config"]["topicToRender"] == "/log"
    values = [s["value"] for p in panels if p["panelType"] == "Plot" for s in p["config"]["paths"]]
    assert {"/metrics.dist_min", "/metrics.dist_thr", "/metrics.comp_max", "/metrics.comp_thr",
            "/metrics.clear_obj", "/metrics.clear_thr", "/fleet.est.z"} == set(values)
    for v in [*values, "/fleet.est.z[3]", "/fleet.truth.z[3]", "/fleet.vbat[3]"]:  # docs/logging.md's paths too
        topic, *path = v.split(".")
        field = _field(ALL_SCHEMAS[TOPIC_SCHEMAS[topic]], path)
        assert "number" in json.dumps(field.get("type")) or "number" in json.dumps(field.get("items", {})), v


def test_the_scene_encoder_gives_the_scenes_json():
    """cfflock.log.fastjson.SceneEncoder encodes the static entities once: its bytes decode to Scene.update's."""
    import json

    from cfflock.log.fastjson import SceneEncoder
    from cfflock.log.schema import encode_json

    rng = np.random.default_rng(4)
    scene = fx.Scene([f"cf{i}" for i in range(9)], np.array([[0, 0, 0.2], [1, 1, 0.1]]), [-2, -2, 0], [2, 2, 2])
    enc = SceneEncoder(scene)
    for k in range(5):
        pos = rng.uniform(-1, 1, (9, 3))
        sp = None if k == 0 else pos + 0.1
        target = None if k == 1 else np.array([0, 0, 1.0])
        t_ns = 1_700_000_000_123_456_789 + k * 10**8
        assert json.loads(enc.encode(t_ns, pos, target, sp)) == json.loads(encode_json(scene.update(t_ns, pos,
                                                                                                    target, sp)))


@pytest.mark.parametrize("n", [fx.LABEL_MAX + 1, 300])
def test_the_compiled_scene_of_a_large_flock_is_the_scenes_json(n):
    """Above LABEL_MAX drones the spheres and set-point segments are written by a compiled kernel: the message
    decodes to Scene.update's for rows with NaN or infinite values, no set-points, and values that round to
    the millimetre (-0.0004 -> 0.0), and the drones never go through the general (dict) path."""
    import json

    from cfflock.log.fastjson import SceneEncoder
    from cfflock.log.schema import encode_json

    rng = np.random.default_rng(n)
    scene = fx.Scene([f"cf{i}" for i in range(n)], np.array([[0, 0, 0.2]]), [-9, -9, 0], [9, 9, 9])
    enc = SceneEncoder(scene)
    general = []
    moving = scene.moving
    enc.scene = fx.Scene.__new__(fx.Scene)
    enc.scene.__dict__.update(scene.__dict__)
    enc.scene.moving = lambda ts, p, *a: general.append(len(p)) or moving(ts, p, *a)  # type: ignore[method-assign]
    for k in range(12):
        pos = rng.uniform(-8, 8, (n, 3))
        pos[rng.integers(0, n, 3), rng.integers(0, 3)] = np.nan
        pos[0] = (-0.0004, 0.0004, 1e-9)
        sp = None if k % 4 == 0 else pos + rng.normal(0, 0.1, (n, 3))
        if sp is not None and k % 3 == 0:
            sp[rng.integers(0, n, 4), 1] = np.inf
        if k == 5:
            sp[:] = np.nan  # no segment at all: the set-points entity has no line
        target = None if k % 2 else np.array([0, 0, 1.0])
        t_ns = 1_700_000_000_123_456_789 + k * 10**8
        assert json.loads(enc.encode(t_ns, pos, target, sp)) == json.loads(encode_json(scene.update(t_ns, pos,
                                                                                                    target, sp)))
    assert set(general) == {0}  # only the target entity, built with no drones
