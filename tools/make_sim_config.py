"""Write config/skelfuse.toml, the simulated cell that `make run` uses, from the simulator's
default camera placement (run again after changing skelfuse.sim.cell.default_cameras)."""

from __future__ import annotations

import sys
from pathlib import Path

from skelfuse.sim.cell import default_cameras
from skelfuse.sim.config import render

if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("config/skelfuse.toml")
    target.write_text(render(default_cameras(2)))
    print(f"wrote {target}")
