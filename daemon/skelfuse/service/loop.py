"""What every skelfuse loop does each turn, the daemon's and the camera node's: take the
frames the sources queued, oldest capture first, and tell when a replay has ended; and
the signals both answer."""

from __future__ import annotations

import queue
import signal
import threading
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from skelfuse.observation import Observation
from skelfuse.sources import FrameQueue


class Queued(Protocol):
    """What a loop reads of a source each turn."""

    @property
    def queues(self) -> Mapping[str, FrameQueue]: ...

    @property
    def finished(self) -> threading.Event: ...


def take_frames(source: Queued) -> list[tuple[float, Observation]]:
    """Every frame the source's queues hold, as (monotonic arrival, observation), in capture
    order across cameras (what arrived together is handled oldest first)."""
    items = [item for q in source.queues.values() for item in q.drain()]
    items.sort(key=lambda item: item[1].t)
    return items


def replay_done(source: Queued, exit_at_end: bool) -> bool:
    """``--exit-at-end``: the source has nothing more to deliver and every queue is empty."""
    drained = not any(q.size() for q in source.queues.values())
    return exit_at_end and source.finished.is_set() and drained


def install_signals(stop: Callable[..., Any], reload: Callable[..., Any] | None = None) -> None:
    """SIGTERM and SIGINT stop the loop; SIGHUP reloads (where the loop can).

    The handlers only hand the signal to a relay thread, which calls ``stop`` or
    ``reload``. A Python signal handler runs in the main thread between two of its
    bytecodes, possibly while that thread holds a lock: a handler that set a
    ``threading.Event`` itself could wait for the lock of the very event the loop was
    waiting on, for ever (a SIGHUP storm hung the daemon so in CI, deaf to SIGTERM after
    it). ``queue.SimpleQueue.put`` is reentrant, safe in a handler; the relay thread takes
    any lock in the ordinary way."""
    relay: queue.SimpleQueue[int] = queue.SimpleQueue()
    actions: dict[int, Callable[..., Any]] = {signal.SIGTERM: stop, signal.SIGINT: stop}
    if reload is not None:
        actions[signal.SIGHUP] = reload

    def hand_over(signum: int, _frame: object) -> None:
        relay.put(signum)

    def run_relay() -> None:
        while True:
            signum = relay.get()
            actions[signum](signum, None)

    threading.Thread(target=run_relay, name="signal-relay", daemon=True).start()
    for signum in actions:
        signal.signal(signum, hand_over)
