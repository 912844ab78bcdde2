"""The view's scene (pure): people, zones, robot, cameras as Foxglove messages, encoded by
the SDK and decoded with Foxglove's own protobuf classes, as a client decodes them; junk
from the network left out; the writer's zone states, deletions and staleness note."""

from __future__ import annotations

import math
from pathlib import Path

import foxglove
import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from skelfuse.config import load_config
from skelfuse.geometry import quaternion
from skelfuse.observation import Observation, PersonView
from skelfuse.safety.settings import ZoneConfig
from skelfuse.safety.zones import Box, Cylinder, Prism
from skelfuse.skeleton import N_JOINTS, Joint, Link
from skelfuse.view import scene
from skelfuse.view.writer import ViewWriter

ROOT = Path(__file__).resolve().parents[2]
T = 1_718_000_000.25


def _decode_entity(e: object) -> SceneEntity:
    out = SceneEntity()
    out.ParseFromString(e.encode())  # type: ignore[attr-defined]
    return out


def _person(pid: int = 3, drop: tuple[str, ...] = ()) -> dict[str, object]:
    rng = np.random.default_rng(pid)
    joints = {j.key: rng.normal(size=3).round(3).tolist() for j in Joint if j.key not in drop}
    return {"id": pid, "state": "confirmed", "valid": True, "joints": joints}


def test_a_person_has_two_points_per_link_whose_ends_are_given():
    e = _decode_entity(scene.person_entity(_person(), T))
    assert e.id == "person/3"
    assert e.frame_id == "world"
    assert len(e.lines) == 1
    assert e.lines[0].type == 2
    assert len(e.lines[0].points) == 2 * len(Link)
    assert len(e.spheres) == N_JOINTS
    assert e.texts[0].text == "person 3 confirmed"
    assert e.timestamp.seconds == int(T)
    assert abs(e.timestamp.nanos - 250_000_000) < 10
    # a wrist left out (bounded only): its forearm is not drawn, the rest is
    e = _decode_entity(scene.person_entity(_person(drop=("left_wrist",)), T))
    assert len(e.lines[0].points) == 2 * (len(Link) - 1)
    assert len(e.spheres) == N_JOINTS - 1
    # the segment of the spine link runs from the pelvis to the spine joint
    person = _person()
    e = _decode_entity(scene.person_entity(person, T))
    first = [(p.x, p.y, p.z) for p in e.lines[0].points[:2]]
    joints = person["joints"]
    assert isinstance(joints, dict)
    assert np.allclose(first, [joints["pelvis"], joints["spine"]])


def test_colours_are_stable_per_id_and_an_invalid_person_is_not_drawn():
    a = _decode_entity(scene.person_entity(_person(1), T))
    b = _decode_entity(scene.person_entity(_person(9), T))  # 9 % 8 == 1
    assert a.lines[0].color == b.lines[0].color
    c = _decode_entity(scene.person_entity(_person(2), T))
    assert c.lines[0].color != a.lines[0].color
    assert scene.person_entity({**_person(), "valid": False}, T) is None
    assert scene.person_entity({**_person(), "joints": {}}, T) is None


@pytest.mark.parametrize(
    "junk",
    [
        {"id": "3", "joints": {"pelvis": [0, 0, 1]}},
        {"id": True, "joints": {"pelvis": [0, 0, 1]}},
        {"id": -1, "joints": {"pelvis": [0, 0, 1]}},
        {"id": 4, "joints": "pelvis"},
        {"id": 4, "joints": {"pelvis": [0, 0]}},
        {"id": 4, "joints": {"pelvis": ["0", 0, 1]}},
        {"id": 4, "joints": {"pelvis": [math.nan, 0, 1]}},
        {"id": 4, "joints": {"pelvis": [1e308, 1e308, 1e308]}},
        {"id": 4, "joints": {"pelvis": [True, 0, 1]}},
        {"id": 4, "joints": {"nose": [0, 0, 1]}},
    ],
)
def test_junk_from_the_network_is_left_out_of_the_picture(junk: dict[str, object]):
    """Nothing drawn where nothing is known: a bad id, or no joint that is a finite
    [x, y, z] of a known joint name (1e308 * 3 overflows to inf)."""
    assert scene.person_entity(junk, T) is None


def _zone(shape: Box | Cylinder | Prism, name: str = "z") -> ZoneConfig:
    return ZoneConfig(name, "s", "protective", shape)


def test_zones_take_the_colour_of_their_state():
    box = _zone(Box((0, 0, 0), (2, 1, 2), yaw_deg=90))
    for state, rgba in scene.STATE_COLOURS.items():
        e = _decode_entity(scene.zone_entity(box, state, 0.4, T))
        c = e.cubes[0].color
        assert np.allclose([c.r, c.g, c.b, c.a], rgba)
        assert state in e.texts[0].text
        assert "0.40 m" in e.texts[0].text
    e = _decode_entity(scene.zone_entity(box, "bogus", None, T))
    c = e.cubes[0].color
    assert np.allclose([c.r, c.g, c.b, c.a], scene.STATE_COLOURS["unknown"])
    cube = e.cubes[0]
    assert (cube.size.x, cube.size.y, cube.size.z) == (2, 1, 2)
    assert (cube.pose.position.x, cube.pose.position.y, cube.pose.position.z) == (1, 0.5, 1)
    # yaw 90 degrees about z: the quaternion (w, z) = (cos 45, sin 45)
    o = cube.pose.orientation
    assert np.allclose([o.w, o.x, o.y, o.z], [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])


def test_a_cylinder_zone_is_a_cylinder_of_its_radius_and_height():
    zone = _zone(Cylinder((0.5, -1.0), 0.45, 0.0, 2.2))
    c = _decode_entity(scene.zone_entity(zone, "stop", 0.0, T)).cylinders[0]
    assert np.allclose([c.size.x, c.size.y, c.size.z], [0.9, 0.9, 2.2])
    assert np.allclose([c.pose.position.x, c.pose.position.y, c.pose.position.z], [0.5, -1, 1.1])
    assert c.top_scale == 1
    assert c.bottom_scale == 1


def _area(tris: np.ndarray) -> float:
    u, v = tris[:, 1, :2] - tris[:, 0, :2], tris[:, 2, :2] - tris[:, 0, :2]
    return float(0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]).sum())


@pytest.mark.parametrize("clockwise", [False, True])
def test_a_prism_over_a_concave_polygon_is_closed_by_triangles_of_its_area(clockwise: bool):
    """An L-shaped floor (area 3): floor and roof each covered exactly once (no triangle
    outside the polygon would keep the sum at 3), walls as two triangles per edge."""
    poly = [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)]
    if clockwise:
        poly = poly[::-1]
    zone = _zone(Prism(tuple(poly), 0.0, 2.0))
    e = _decode_entity(scene.zone_entity(zone, "warn", None, T))
    pts = np.array([(p.x, p.y, p.z) for p in e.triangles[0].points]).reshape(-1, 3, 3)
    floor = pts[np.all(pts[:, :, 2] == 0.0, axis=1)]
    roof = pts[np.all(pts[:, :, 2] == 2.0, axis=1)]
    assert len(floor) == len(roof) == len(poly) - 2
    assert _area(floor) == pytest.approx(3.0)
    assert _area(roof) == pytest.approx(3.0)
    walls = len(pts) - len(floor) - len(roof)
    assert walls == 2 * len(poly)
    centroids = floor.mean(axis=1)[:, :2]
    inside = Prism(tuple(poly), -1, 1).distance(np.c_[centroids, np.zeros(len(centroids))])
    assert np.all(inside == 0.0)


def test_robot_capsules_run_along_their_links():
    points = np.array([[0.0, 0.0, 0.75], [0.0, 0.0, 1.1], [0.3, 0.0, 1.5]])
    e = _decode_entity(scene.robot_entity(points, np.array([0.1, 0.07]), T))
    assert len(e.cylinders) == 2
    assert len(e.spheres) == 4
    c = e.cylinders[1]
    assert c.size.z == pytest.approx(0.5)
    assert c.size.x == pytest.approx(0.14)
    o = c.pose.orientation
    axis = quaternion.rotate(np.array([o.w, o.x, o.y, o.z]), np.array([0.0, 0.0, 1.0]))
    assert np.allclose(axis, [0.6, 0.0, 0.8])
    assert np.allclose([c.pose.position.x, c.pose.position.z], [0.15, 1.3])


def test_a_camera_is_drawn_in_its_own_frame_and_tf_places_it():
    cfg = load_config(ROOT / "config" / "skelfuse.toml")
    cam = cfg.cameras[0]
    e = _decode_entity(scene.camera_entity(cam, T))
    assert e.frame_id == "camera/left"
    assert e.texts[0].text == "left"
    pts = np.array([(p.x, p.y, p.z) for p in e.lines[0].points])
    assert pts.shape == (16, 3)
    # the corners lie on the image's corner rays at the frustum's depth
    corner = pts[1]
    assert corner[2] == pytest.approx(scene.FRUSTUM_DEPTH_M)
    intr = cam.intrinsics
    assert intr is not None
    assert corner[0] / corner[2] * intr.fx + intr.cx == pytest.approx(0.0)
    tf = FrameTransforms()
    tf.ParseFromString(scene.camera_transforms(cfg.cameras, T).encode())
    assert [t.child_frame_id for t in tf.transforms] == ["camera/left", "camera/right"]
    t0 = tf.transforms[0]
    q = np.array([t0.rotation.w, t0.rotation.x, t0.rotation.y, t0.rotation.z])
    p_cam = np.array([0.1, -0.2, 1.5])
    shift = np.array([t0.translation.x, t0.translation.y, t0.translation.z])
    world = quaternion.rotate(q, p_cam) + shift
    assert np.allclose(world, cam.to_world[:3, :3] @ p_cam + cam.to_world[:3, 3])


def test_a_cameras_raw_joints_are_spheres_for_every_person_it_reports():
    joints = np.full((N_JOINTS, 3), np.nan)
    joints[Joint.PELVIS] = [0.1, 0.2, 2.0]
    joints[Joint.LEFT_WRIST] = [0.3, 0.0, 1.8]
    single = Observation(T, "left", joints)
    u = SceneUpdate()
    u.ParseFromString(scene.observation_update(single, T).encode())
    assert len(u.entities) == 1
    assert u.entities[0].frame_id == "camera/left"
    assert len(u.entities[0].spheres) == 2
    people = Observation(T, "left", joints, people=(PersonView(joints), PersonView(joints)))
    u.ParseFromString(scene.observation_update(people, T).encode())
    assert len(u.entities[0].spheres) == 4


def _writer() -> ViewWriter:
    return ViewWriter(load_config(ROOT / "config" / "zones-example.toml"), foxglove.Context())


def _scene(writer: ViewWriter, t: float, note: str = "") -> SceneUpdate:
    """One scene as a client decodes it."""
    u = SceneUpdate()
    u.ParseFromString(writer.scene(t, note).encode())
    return u


def _zones_message(states: list[str], zone_set: str = "production") -> dict[str, object]:
    names = ["robot", "approach"][: len(states)]
    return {
        "t": T,
        "zone_set": zone_set,
        "state": "unknown",
        "zones": [
            {"name": n, "state": s, "distance_m": 0.0, "persons": []}
            for n, s in zip(names, states, strict=True)
        ],
    }


def _colour_of(e: SceneEntity) -> list[float]:
    prim = (e.cubes or e.cylinders or e.triangles)[0]
    return [prim.color.r, prim.color.g, prim.color.b, prim.color.a]


def test_the_writer_colours_the_active_set_and_deletes_what_is_gone():
    writer = _writer()
    writer.skeleton([_person(1), _person(2)])
    writer.zones(_zones_message(["stop", "warn"]))
    ids = {e.id: e for e in _scene(writer, T).entities}
    assert {"person/1", "person/2", "zone/robot", "zone/approach", "robot"} <= set(ids)
    assert {"camera/left", "camera/right"} <= set(ids)
    assert np.allclose(_colour_of(ids["zone/robot"]), scene.STATE_COLOURS["stop"])
    assert np.allclose(_colour_of(ids["zone/approach"]), scene.STATE_COLOURS["warn"])
    # person 2 leaves, the set switches to 'setup' (one prism zone named robot)
    writer.skeleton([_person(1)])
    writer.zones(_zones_message(["clear"], "setup"))
    u = _scene(writer, T + 0.1)
    assert sorted(d.id for d in u.deletions) == ["person/2", "zone/approach"]
    robot_zone = next(e for e in u.entities if e.id == "zone/robot")
    assert robot_zone.triangles
    assert np.allclose(_colour_of(robot_zone), scene.STATE_COLOURS["clear"])


def test_the_writer_never_colours_a_zone_it_was_not_told_about():
    """A message whose zone names differ from the config, an unknown set, or the view's
    own 'no data' note: grey, with the reason."""
    writer = _writer()
    msg = _zones_message(["clear", "clear"])
    zones = msg["zones"]
    assert isinstance(zones, list)
    zones[0]["name"] = "other"
    writer.zones(msg)
    ids = {e.id: e for e in _scene(writer, T).entities}
    assert np.allclose(_colour_of(ids["zone/robot"]), scene.STATE_COLOURS["unknown"])
    assert np.allclose(_colour_of(ids["zone/approach"]), scene.STATE_COLOURS["clear"])
    writer.zones(_zones_message(["clear", "clear"], "nosuchset"))
    for e in _scene(writer, T).entities:
        if e.id.startswith("zone/"):
            assert np.allclose(_colour_of(e), scene.STATE_COLOURS["unknown"])
            assert "not in this config" in e.texts[0].text
    writer.skeleton([_person(1)])
    writer.zones(_zones_message(["clear", "clear"]))
    assert "person/1" in {e.id for e in _scene(writer, T).entities}
    u = _scene(writer, T + 1.2, note="no data: no zones message for 1.2 s")
    assert not any(e.id.startswith("person/") for e in u.entities)
    assert "person/1" in {d.id for d in u.deletions}
    for e in u.entities:
        if e.id.startswith("zone/"):
            assert np.allclose(_colour_of(e), scene.STATE_COLOURS["unknown"])
            assert "no data" in e.texts[0].text


def _leaves(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict)
    return _leaves(node["first"]) + _leaves(node["second"])


def test_the_shipped_layout_is_the_example_cells_and_names_only_served_paths():
    """deploy/foxglove-layout.json is what `skelfuse view --layout` writes for the example
    cell (so it never drifts); every panel is placed once; every topic it reads is one the
    view serves; a zone's state path resolves in a zones message."""
    from skelfuse.view.layout import layout, layout_json

    cfg = load_config(ROOT / "config" / "zones-example.toml")
    shipped = (ROOT / "deploy" / "foxglove-layout.json").read_text()
    assert shipped == layout_json(cfg)
    data = layout(cfg)
    panels = data["configById"]
    assert sorted(_leaves(data["layout"])) == sorted(panels)
    assert {p.split("!")[0] for p in panels} == {"3D", "StateTransitions", "Table", "Plot"}
    served = {"/skelfuse/scene", "/skelfuse/status", "/skelfuse/zones"} | {
        f"/skelfuse/cameras/{c.name}" for c in cfg.cameras
    }
    assert set(panels["3D!skelfuse"]["topics"]) == served - {"/skelfuse/status", "/skelfuse/zones"}
    assert panels["3D!skelfuse"]["followTf"] == "world"
    paths = [s["value"] for p in ("StateTransitions!zones", "Plot!age") for s in panels[p]["paths"]]
    assert {v.split(".", 1)[0] for v in paths} <= served
    msg = _zones_message(["stop", "warn"])
    for value in paths:
        topic, _, field = value.partition(".")
        if topic != "/skelfuse/zones":
            continue
        node: object = msg
        for part in field.replace("[", ".").replace("]", "").split("."):
            node = node[int(part)] if part.isdigit() else node[part]  # type: ignore[index]
        assert node in scene.STATE_COLOURS


def test_the_live_view_draws_the_robot_from_its_state_only_where_the_daemon_uses_it():
    """``[robot] source = "zenoh"``: the robot state's links are drawn; a static robot is
    not replaced by whatever a peer puts on robot/state."""
    import io
    import json
    import time
    from dataclasses import replace

    from skelfuse.view.live import LiveView

    base = load_config(ROOT / "config" / "zones-example.toml")
    state = {
        "t": time.time(),
        "points": [[0, 0, 0.75], [0, 0, 1.2], [0.3, 0, 1.4], [0.5, 0, 1.4]],
        "radii": [0.1, 0.08, 0.05],
    }
    for source, cylinders in (("zenoh", 3), ("static", 2)):
        robot = replace(base.safety.robot, source=source)
        cfg = replace(base, safety=replace(base.safety, robot=robot))
        writer = ViewWriter(cfg, foxglove.Context())
        live = LiveView(cfg, writer, io.StringIO())
        live.handle("skelfuse/sim/robot/state", json.dumps(state).encode(), 0.0)
        ids = {e.id: e for e in _scene(writer, T).entities}
        assert len(ids["robot"].cylinders) == cylinders


def test_the_live_view_leaves_out_zones_messages_off_its_clock():
    import io
    import json
    import time

    from skelfuse.view.live import MAX_SKEW_S, LiveView

    cfg = load_config(ROOT / "config" / "zones-example.toml")
    writer = ViewWriter(cfg, foxglove.Context())
    err = io.StringIO()
    live = LiveView(cfg, writer, err)
    for skew in (MAX_SKEW_S + 1.0, -(MAX_SKEW_S + 1.0)):
        msg = {**_zones_message(["clear", "clear"]), "t": time.time() + skew}
        live.handle("skelfuse/sim/zones", json.dumps(msg).encode(), 0.0)
    assert writer.zones_message is None
    assert live.refused["skelfuse/sim/zones"] == 2
    assert "off this box's clock" in err.getvalue()
    good = {**_zones_message(["stop", "clear"]), "t": time.time()}
    live.handle("skelfuse/sim/zones", json.dumps(good).encode(), 0.0)
    assert writer.zones_message is not None
    assert writer.scenes == 1  # a zones message draws a scene at once


def test_a_persons_radii_are_faint_spheres_of_their_size():
    person = {**_person(), "radius": {"pelvis": 0.25, "left_wrist": 0.4, "spine": 50.0}}
    person["radius"]["right_wrist"] = "big"  # junk: left out
    e = _decode_entity(scene.radius_entity(person, T))
    assert e.id == "person/3/radius"
    sizes = sorted(round(s.size.x, 6) for s in e.spheres)
    assert sizes == [0.5, 0.8, 2 * scene.MAX_DRAWN_RADIUS_M]
    assert all(s.color.a == pytest.approx(scene.RADIUS_ALPHA) for s in e.spheres)
    assert scene.radius_entity({**_person(), "radius": {}}, T) is None
    assert scene.radius_entity(_person(), T) is None  # no radii given
