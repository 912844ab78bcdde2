"""The cell config (TOML) of a simulated cell, as text."""

from __future__ import annotations

from collections.abc import Sequence

from skelfuse.sim.cell import SimCamera

HEADER = """\
# The built-in simulated work cell (what `make run` plays). Written by
# tools/make_sim_config.py from skelfuse.sim.cell.default_cameras; keys in docs/config.md.
# World frame: metres, z up, floor at z = 0, robot base at (0, 0, 0.75) on a table.

[cell]
name = "sim"

[fusion]
mode = "improved"   # or "paper": the method exactly as published

[sim]
seed = 0
task = "static"     # static | dynamic | a BVH file path
touches_per_wrist = 50
trackers = ["mediapipe_2d"]
"""


def render(cameras: Sequence[SimCamera], header: str = HEADER, people: int = 1) -> str:
    """A cell config (TOML) for simulated cameras; ``people``: ``[sim] people`` (the
    daemon's simulated cell: a worker and ``people - 1`` passers-by)."""
    if people > 1:
        header = header.replace(
            'trackers = ["mediapipe_2d"]\n',
            'trackers = ["mediapipe_2d"]\n'
            f"people = {people}         # the worker at the table and passers-by behind\n",
        )
    out = [header]
    for cam in cameras:
        rows = ",\n".join("  [" + ", ".join(f"{x:.9f}" for x in row) + "]" for row in cam.to_world)
        i = cam.intrinsics
        out.append(
            f'\n[[cameras]]\nname = "{cam.name}"\nsource = "sim"\n'
            f"to_world = [\n{rows},\n]\n"
            f"intrinsics = {{ width = {i.width}, height = {i.height}, fx = {i.fx}, fy = {i.fy}, "
            f"cx = {i.cx}, cy = {i.cy} }}\n"
        )
    return "".join(out)


ZONES_EXAMPLE = """
# Zones of the simulated cell (docs/safety.md). The robot stands on a table at the origin,
# the person in front of it (+y).

[safety]
zone_set = "production"
hold_ms = 500
warning_margin_m = 0.3

[[zones]]
name = "robot"            # slot 0: reaching into the robot's reach is a STOP
set = "production"
level = "protective"
shape = "cylinder"
center = [0.0, 0.0]
radius = 0.45
z_min = 0.0
z_max = 2.2
restart_interlock = false

[[zones]]
name = "approach"         # slot 1: standing at the table is a WARN
set = "production"
level = "warning"
shape = "box"
min = [-1.0, 0.3, 0.0]
max = [1.0, 1.0, 2.2]

[[zones]]
name = "robot"            # during set-up the arm is slow: a smaller protective zone
set = "setup"
level = "protective"
shape = "prism"
polygon = [[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]]
z_min = 0.0
z_max = 2.2

# Speed and separation monitoring (ISO/TS 15066): the robot's base and upper arm as fixed
# capsules (drawn by `skelfuse view` too). A real cell's robot controller publishes its
# links on skelfuse/<cell>/robot/state instead (source = "zenoh", docs/safety.md).
[robot]
source = "static"
points = [[0.0, 0.0, 0.75], [0.0, 0.0, 1.10], [0.25, 0.0, 1.30]]
radii = [0.10, 0.07]
speed_m_s = 0.5
"""
