"""The daemon (``skelfuse run``) in parts, one file each:

- ``daemon.py``: the loop and what it owns (sources, chain, line, network), start to stop;
- ``control.py``: control messages handed over from Zenoh's threads to the loop, and to
  the chain;
- ``network.py``: the Zenoh session, its publishers and subscribers, reopened with back-off;
  what goes out after each fused frame;
- ``reload.py``: what a SIGHUP reads and rebuilds (a pure plan);
- ``status.py``: the status line and message, readiness, camera changes and drops logged;
- ``recorder.py``: ``--record``;
- ``cpu.py``: the CPU wake-up latency asked of the kernel while the daemon runs;
- ``loop.py``: what every loop does each turn (the camera node's too);
- ``clocks.py``: the steady wall clock, back-off and the loop's timers;
- ``systemd.py``: sd_notify (shared with ``skelfuse camera-node``).
"""

from skelfuse.service.clocks import Backoff, Every, SteadyWall
from skelfuse.service.daemon import Daemon, run_daemon
from skelfuse.service.systemd import Notifier

__all__ = ["Backoff", "Daemon", "Every", "Notifier", "SteadyWall", "run_daemon"]
