"""Scene files: round trips and every refusal names the file, the entry and the problem."""

from __future__ import annotations

import copy
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fly360.errors import Fly360Error
from fly360.scene import Box, Cylinder, Plane, Scene, Sphere
from fly360.scene.io import load_scene, save_scene, scene_from_dict, scene_to_dict


def valid() -> dict:
    return {
        "version": 1,
        "name": "park-0007",
        "ground": {"z": 0.0, "material": "grass"},
        "ceiling": None,
        "spheres": [{"center": [3.0, 1.0, 2.5], "radius": 0.8, "material": "foliage", "velocity": [0, 0, 0]}],
        "cylinders": [
            {"center": [3.0, 1.0, 1.0], "radius": 0.2, "half_length": 1.0, "axis": "z", "material": "bark"},
            {"center": [0.0, 5.0, 2.0], "radius": 0.1, "half_length": 3.0, "axis": "x", "material": "metal"},
        ],
        "boxes": [{"center": [8.0, -4.0, 3.0], "half_extents": [2.0, 1.0, 3.0], "yaw": 0.3, "material": "concrete"}],
    }


def test_design_example_reads_as_written() -> None:
    s = scene_from_dict(valid())
    assert s.name == "park-0007" and s.ground == Plane(0.0, "grass") and s.ceiling is None
    assert s.spheres == [Sphere((3.0, 1.0, 2.5), 0.8, "foliage", (0.0, 0.0, 0.0))]
    assert s.cylinders[1] == Cylinder((0.0, 5.0, 2.0), 0.1, 3.0, "x", "metal")
    assert s.boxes == [Box((8.0, -4.0, 3.0), (2.0, 1.0, 3.0), 0.3, "concrete")]


def test_defaults_absent_and_null() -> None:
    s = scene_from_dict({"version": 1})
    assert s.ground == Scene().ground and s.ceiling is None and s.num_primitives == 0 and s.spawn_points == []
    s = scene_from_dict({"version": 1, "ground": None, "spheres": [], "boxes": None})
    assert s.ground is None
    s = scene_from_dict({"version": 1, "cylinders": [{"center": [0, 0, 1], "radius": 1, "half_length": 1}]})
    assert s.cylinders[0] == Cylinder((0.0, 0.0, 1.0), 1.0, 1.0, "z", "grey", (0.0, 0.0, 0.0))


def test_unknown_material_is_accepted() -> None:
    d = valid()
    d["spheres"][0]["material"] = "unobtainium"
    assert scene_from_dict(d).spheres[0].material == "unobtainium"


def test_file_round_trip_with_extras(tmp_path) -> None:
    scene = Scene(
        name="mixed",
        ground=None,
        ceiling=Plane(6.5, "ceiling"),
        spheres=[Sphere((1.0, 2.0, 3.0), 0.5, "glass", (0.5, -1.25, 0.0))],
        cylinders=[Cylinder((0.1, 0.2, 0.3), 0.05, 4.0, "y", "rust", (0.0, 0.0, 0.3))],
        boxes=[Box((-3.0, 4.0, 1.0), (0.5, 0.25, 1.0), -2.5, "brick")],
        bounds=(-10.0, 10.0, -5.0, 5.5),
        spawn_points=[(0.0, 0.0, 1.5), (2.0, -1.0, 2.25)],
    )
    path = tmp_path / "s.json"
    save_scene(scene, path)
    assert load_scene(path) == scene
    d = json.loads(path.read_text())
    assert "velocity" not in d["boxes"][0] and d["spheres"][0]["velocity"] == [0.5, -1.25, 0.0]


finite = st.floats(-1e4, 1e4, allow_nan=False)
positive = st.floats(1e-3, 1e3)
vec = st.tuples(finite, finite, finite)
material = st.sampled_from(["grey", "grass", "bark", "no-such-material"])
spheres = st.builds(Sphere, vec, positive, material, vec)
cylinders = st.builds(Cylinder, vec, positive, positive, st.sampled_from("xyz"), material, vec)
boxes = st.builds(Box, vec, st.tuples(positive, positive, positive), finite, material, vec)


@st.composite
def scenes(draw: st.DrawFn) -> Scene:
    ground = draw(st.none() | st.builds(Plane, st.floats(-100, 100), material))
    ceiling = draw(st.none() | st.builds(Plane, st.floats(200, 300), material))
    x0, y0 = draw(finite), draw(finite)
    bounds = draw(st.none() | st.just((x0, x0 + draw(positive), y0, y0 + draw(positive))))
    return Scene(
        draw(st.text(max_size=12)), ground, ceiling,
        draw(st.lists(spheres, max_size=4)), draw(st.lists(cylinders, max_size=4)), draw(st.lists(boxes, max_size=4)),
        bounds, draw(st.lists(vec, max_size=3)),
    )  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(scenes())
def test_round_trip_property(tmp_path_factory, scene: Scene) -> None:
    assert scene_from_dict(scene_to_dict(scene)) == scene
    path = tmp_path_factory.mktemp("rt") / "scene.json"
    save_scene(scene, path)
    assert load_scene(path) == scene


def mutate(path: tuple, value: object) -> dict:
    d = copy.deepcopy(valid())
    target = d
    for key in path[:-1]:
        target = target[key]
    if value is DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return d


DELETE = object()
BAD = [
    (("version",), DELETE, "missing required key 'version'"),
    (("version",), 2, "version: unsupported version 2"),
    (("version",), True, "version: unsupported version True"),
    (("spherez",), [], "unknown key 'spherez'"),
    (("name",), 7, "name: expected a string, got the number 7"),
    (("ground",), {"material": "grass"}, "ground: missing required key 'z'"),
    (("ground", "z"), "0", "ground.z: expected a number, got a string"),
    (("ceiling",), {"z": -1.0}, "ceiling.z: ceiling (-1.0) must be above the ground (0.0)"),
    (("spheres",), {"center": [0, 0, 0]}, "spheres: expected a list, got an object"),
    (("spheres", 0), [1, 2], "spheres[0]: expected an object, got a list"),
    (("spheres", 0, "radius"), -0.5, "spheres[0].radius: must be > 0, got -0.5"),
    (("spheres", 0, "radius"), 0, "spheres[0].radius: must be > 0, got 0.0"),
    (("spheres", 0, "radius"), float("nan"), "spheres[0].radius: must be finite, got nan"),
    (("spheres", 0, "center"), [1.0, 2.0], "spheres[0].center: expected a list of 3 numbers, got a list of length 2"),
    (("spheres", 0, "center"), [1.0, float("inf"), 2.0], "spheres[0].center[1]: must be finite, got inf"),
    (("spheres", 0, "center"), [1.0, None, 2.0], "spheres[0].center[1]: expected a number, got null"),
    (("spheres", 0, "velocity"), "fast", "spheres[0].velocity: expected a list of 3 numbers, got a string"),
    (("spheres", 0, "velocty"), [1, 0, 0], "spheres[0]: unknown key 'velocty'"),
    (("spheres", 0, "material"), 3, "spheres[0].material: expected a string"),
    (("cylinders", 1, "radius"), -1.0, "cylinders[1].radius: must be > 0"),
    (("cylinders", 1, "half_length"), 0.0, "cylinders[1].half_length: must be > 0"),
    (("cylinders", 1, "half_length"), DELETE, "cylinders[1]: missing required key 'half_length'"),
    (("cylinders", 0, "axis"), "w", "cylinders[0].axis: unknown axis 'w'"),
    (("boxes", 0, "half_extents"), [1.0, -1.0, 1.0], "boxes[0].half_extents[1]: must be > 0, got -1.0"),
    (("boxes", 0, "half_extents"), [1.0, 1.0, 1.0, 1.0], "boxes[0].half_extents: expected a list of 3 numbers"),
    (("boxes", 0, "yaw"), float("-inf"), "boxes[0].yaw: must be finite"),
    (("boxes", 0, "yaw"), False, "boxes[0].yaw: expected a number, got a boolean"),
    (("bounds",), [0, 1, 2], "bounds: expected [xmin, xmax, ymin, ymax]"),
    (("bounds",), [1, 0, 0, 1], "bounds: need xmin < xmax and ymin < ymax"),
    (("spawn_points",), [[0, 0]], "spawn_points[0]: expected a list of 3 numbers"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD, ids=[m for _, _, m in BAD])
def test_bad_entries_are_named(tmp_path, path: tuple, value: object, message: str) -> None:
    file = tmp_path / "bad.json"
    file.write_text(json.dumps(mutate(path, value)))  # Python's json writes NaN / Infinity literals
    with pytest.raises(Fly360Error) as err:
        load_scene(file)
    assert str(err.value).startswith(f"{file}: ")
    assert message in str(err.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{\n  "version": 1,\n  oops\n}', "not valid JSON (line 3"),
        ("[1, 2, 3]", "must hold one JSON object, got a list"),
        ("", "not valid JSON"),
    ],
)
def test_not_a_scene_file(tmp_path, text: str, message: str) -> None:
    file = tmp_path / "x.json"
    file.write_text(text)
    with pytest.raises(Fly360Error, match=str(file)) as err:
        load_scene(file)
    assert message in str(err.value)


def test_missing_file(tmp_path) -> None:
    with pytest.raises(Fly360Error, match="no such scene file"):
        load_scene(tmp_path / "nope.json")


def test_save_refuses_invalid_scene_and_writes_nothing(tmp_path) -> None:
    path = tmp_path / "bad.json"
    with pytest.raises(Fly360Error, match=r"spheres\[0\].radius: must be > 0"):
        save_scene(Scene(spheres=[Sphere((0, 0, 0), -1.0)]), path)
    with pytest.raises(Fly360Error, match=r"boxes\[0\].center\[2\]: must be finite"):
        save_scene(Scene(boxes=[Box((0, 0, math.nan), (1, 1, 1))]), path)
    assert not path.exists()
