"""Write config/skelfuse.toml, the simulated cell that `make run` uses, and beside it
config/zones-example.toml (the same cell with zones), from the simulator's default camera
placement (run again after changing skelfuse.sim.cell.default_cameras)."""

from __future__ import annotations

import sys
from pathlib import Path

from skelfuse.sim.cell import default_cameras
from skelfuse.sim.config import ZONES_EXAMPLE, render

if __name__ == "__main__":
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("config")
    cell = render(default_cameras(2), people=2)
    for name, text in (("skelfuse.toml", cell), ("zones-example.toml", cell + ZONES_EXAMPLE)):
        (folder / name).write_text(text)
        print(f"wrote {folder / name}")
