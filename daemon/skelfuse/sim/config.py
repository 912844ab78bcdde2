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


def render(cameras: Sequence[SimCamera], header: str = HEADER) -> str:
    """A cell config (TOML) for simulated cameras."""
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
