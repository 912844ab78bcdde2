"""The ``zenoh`` source: cameras that another box (``skelfuse camera-node``) publishes.

Each frame arrives on ``skelfuse/<cell>/camera/<name>/observation`` in the observation
format, its capture time on the node's clock. The boxes' clocks must agree (chrony or
PTP): fusion compares capture times across cameras and judges staleness against its own
clock. So this source measures each node's clock offset the way NTP does: it asks the
node's clock queryable once a second and takes ``offset = t_node - (t_sent + t_back)/2``
from the reply with the shortest round trip of the last few; the status message reports
it, and a node whose offset is over ``[daemon] max_clock_offset_ms`` is logged and its
cameras count as stale until it is back within (fail-safe). Frames are not shifted by the
estimate: a synchronised clock is the contract; the estimate checks it.

A message that does not parse, names a camera other than its key, comes from another
writer than the camera's ``node``, or goes back in time is rejected: counted per camera and
reason, logged (the 1st, 10th and every 100th), never used.

One writer per camera (:class:`WriterCheck`): a camera whose frames come from two writers at
once (two attachments, or ``seq``/``t`` that go back without the gap of a restart) counts as
stale, and the cell UNKNOWN, with the reason "two writers" until one of them has been quiet
for the staleness window; meanwhile no frame of that camera is used. So a faster impostor
stream, even one that knows the node's name, can stop the cell but never push the real
stream out.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from skelfuse.config import CellConfig
from skelfuse.configcheck import is_number
from skelfuse.errors import InputError
from skelfuse.jsonin import CONTROL_LIMIT, PayloadError, load_json, quote
from skelfuse.logs import fields, worth_logging
from skelfuse.monitoring import CameraState
from skelfuse.observation import parse_observation
from skelfuse.sources import FrameQueue, SourceDefaults
from skelfuse.wire import camera_of_observation_key, clock_key, node_of_clock_key, observation_key

log = logging.getLogger("skelfuse.source.zenoh")

CLOCK_PERIOD_S = 1.0
CLOCK_SAMPLES = 8
"""Round trips kept per node; the shortest gives the offset (least queueing in it)."""


@dataclass
class WriterCheck:
    """One zenoh camera's stream: is it one writer? (numbers in, a refusal reason out).

    A writer numbers its frames of the camera (``seq``, +1 per frame, from 0 at its start)
    and stamps them in order (``t``). Frames in order move forward in both; frames may be
    lost on the way (a gap in ``seq``). A stream that goes back in either, without the gap
    of a restart (no frame for the staleness window: then any ``seq`` starts it again), or
    frames with two attachments within the window, are two writers interleaved.
    """

    window_s: float
    """The staleness window: how long one writer must be quiet before the doubt ends."""
    node: str | None = None
    """The configured node (the only attachment taken); None: any one writer."""
    prev: tuple[int, float, float] | None = None
    """(seq, t, arrival) of the last frame received (taken or not)."""
    attachments: dict[str, float] = field(default_factory=dict)
    """Attachment -> arrival of its last frame."""
    doubt_until: float = -math.inf
    """Arrival time until which the camera has two writers."""
    last_taken_t: float = -math.inf

    def doubted(self, now: float) -> bool:
        return now < self.doubt_until

    def check(self, seq: int, t: float, attachment: str, arrival: float) -> str | None:
        """The reason to refuse this frame (None: take it); records it either way."""
        if self.node is not None and attachment != self.node:
            return "wrong node"  # never a writer of this camera: does not touch the stream
        self.attachments[attachment] = arrival
        for a, seen in list(self.attachments.items()):
            if arrival - seen >= self.window_s:
                del self.attachments[a]
        interleaved = len(self.attachments) > 1
        if self.prev is not None:
            p_seq, p_t, p_arrival = self.prev
            restart = arrival - p_arrival >= self.window_s
            if not restart and (seq <= p_seq or t <= p_t):
                interleaved = True
        self.prev = (seq, t, arrival)
        if interleaved:
            self.doubt_until = arrival + self.window_s
        if self.doubted(arrival):
            return "two writers"
        if t <= self.last_taken_t:
            return "not after the last"
        self.last_taken_t = t
        return None


def clock_offset(samples: list[tuple[float, float, float]]) -> tuple[float, float]:
    """(offset, round trip) in seconds from ``(t_sent, t_node, t_back)`` samples (NTP)."""
    best = min(samples, key=lambda s: s[2] - s[0])
    sent, node, back = best
    return node - 0.5 * (sent + back), back - sent


class ZenohSource(SourceDefaults):
    """Subscribes to the observations of this config's ``zenoh`` cameras."""

    def __init__(
        self,
        cfg: CellConfig,
        session: Any,
        wakeup: threading.Event | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.cell = cfg.name
        self.session = session
        self.max_offset_s = cfg.daemon.max_clock_offset_ms / 1000.0
        self.future_s = cfg.future_limit_s
        """Frames stamped further ahead of this box's clock are refused."""
        self.clock_refused = 0
        self._wall = wall
        self.queues = {c.name: FrameQueue(c.name, wakeup=wakeup) for c in cfg.cameras}
        self.rejected = dict.fromkeys(self.queues, 0)
        self.refused_by: Counter[tuple[str, str]] = Counter()
        """Rejected frames by (camera, reason)."""
        self._writers = {c.name: WriterCheck(cfg.fusion.staleness_s, c.node) for c in cfg.cameras}
        self._lock = threading.Lock()
        self._clock: dict[str, deque[tuple[float, float, float]]] = {}
        self._node_of: dict[str, str] = {}
        self._clock_bad: set[str] = set()
        self.finished = threading.Event()
        """Never set: remote cameras may always come back."""
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._sub: Any = None
        self._thread = threading.Thread(target=self._clock_loop, name="zenoh-clock", daemon=True)

    def start(self) -> None:
        if self.session is None:
            self.error = RuntimeError("no Zenoh session: the zenoh cameras cannot be received")
            return
        self._sub = self.session.declare_subscriber(observation_key(self.cell), self._on_sample)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception as e:
                log.debug("zenoh undeclare: %s", e)
        if self._thread.is_alive():
            self._thread.join(2.0)

    def link_states(self) -> dict[str, CameraState]:
        """Cameras of a node whose clock is off by more than the limit count as stale: their
        capture times cannot be compared with the others' nor aged (fail-safe); so do the
        cameras with two writers."""
        with self._lock:
            out = {c: CameraState.STALE for c, n in self._node_of.items() if n in self._clock_bad}
        return out | dict.fromkeys(self.doubts(), CameraState.STALE)

    def doubts(self) -> dict[str, str]:
        """Cameras with two writers now: the cell cannot vouch for what it is sent."""
        with self._lock:
            return self._doubts(self._wall())

    def _doubts(self, now: float) -> dict[str, str]:
        return {c: "two writers" for c, w in self._writers.items() if w.doubted(now)}

    # --- observations ------------------------------------------------------------------
    def _reject(self, camera: str, key: str, why: str, reason: str = "malformed") -> None:
        with self._lock:
            self.rejected[camera] = n = self.rejected[camera] + 1
            self.refused_by[camera, reason] += 1
        if worth_logging(n):
            log.warning(
                "%s: message rejected (%d so far): %s", key, n, why, extra=fields(camera=camera)
            )

    def _on_sample(self, sample: Any) -> None:
        """Runs on Zenoh's thread: parse, check, hand over; nothing blocks here."""
        key = str(sample.key_expr)
        camera = camera_of_observation_key(key)
        if camera not in self.queues:
            return  # another camera of the cell (not one this config receives)
        try:
            node = sample.attachment.to_string()[:64] if sample.attachment is not None else ""
        except UnicodeDecodeError:
            node = ""
        try:
            obs = parse_observation(sample.payload.to_bytes(), f"zenoh {key}", 1)
        except InputError as e:
            self._reject(camera, key, str(e))
            return
        if obs.camera != camera:
            self._reject(camera, key, f"field 'camera': expected {camera!r}, got {obs.camera!r}")
            return
        now = self._wall()
        ahead = obs.t - now
        if ahead > self.future_s:  # never let it move the "not after the last" check
            self._reject(
                camera,
                key,
                f"field 't': {ahead:.3f} s ahead of this box's clock "
                f"(limit {self.future_s * 1e3:.0f} ms)",
                "future",
            )
            return
        if obs.seq is None:
            self._reject(
                camera,
                key,
                "field 'seq': expected the writer's frame count (a "
                "camera node numbers its frames), got nothing",
            )
            return
        with self._lock:
            w = self._writers[camera]
            last, was_doubted = w.last_taken_t, w.doubted(now)
            why = w.check(obs.seq, obs.t, node, now)
            if why is None and node:
                self._node_of[camera] = node
        if why == "wrong node":
            self._reject(
                camera,
                key,
                f"attachment {quote(node)}: expected the camera's node {quote(w.node)}",
                why,
            )
        elif why == "two writers":
            if not was_doubted:
                log.error(
                    "%s: frames from two writers (seq %d, t %.3f, attachment %s): the "
                    "camera counts as stale and the cell UNKNOWN until one stops",
                    key,
                    obs.seq,
                    obs.t,
                    quote(node),
                    extra=fields(camera=camera),
                )
            self._reject(
                camera, key, f"seq {obs.seq}, t {obs.t:.3f}, attachment {quote(node)}", why
            )
        elif why is not None:
            self._reject(
                camera, key, f"field 't': {obs.t} is not after the last frame's {last}", why
            )
        else:
            self.queues[camera].put(obs)

    # --- the nodes' clocks -------------------------------------------------------------
    def _clock_loop(self) -> None:
        while not self._stop.wait(CLOCK_PERIOD_S):
            try:
                self.poll_clocks()
            except Exception as e:  # a failed query is no reason to stop receiving
                log.debug("clock query: %s", e)

    def poll_clocks(self, timeout_s: float = 0.5) -> None:
        """One round of clock queries to every node that answers."""
        sent = self._wall()
        for reply in self.session.get(clock_key(self.cell), timeout=timeout_s):
            back = self._wall()
            if reply.ok is None:
                continue
            node = node_of_clock_key(str(reply.ok.key_expr))
            try:
                msg = load_json(reply.ok.payload.to_bytes(), "clock reply", CONTROL_LIMIT)
                t_node = msg["t"] if isinstance(msg, dict) else None
                if not is_number(t_node):
                    raise PayloadError(
                        f"clock reply: field 't': expected Unix seconds, got {quote(t_node)}"
                    )
            except PayloadError as e:
                self.clock_refused += 1
                if worth_logging(self.clock_refused):
                    log.warning("%s: clock reply refused: %s", reply.ok.key_expr, e)
                continue
            if abs(t_node - back) > self.max_offset_s + 1.0:  # absurd: refused, node off
                self.clock_refused += 1
                with self._lock:
                    flipped = node not in self._clock_bad
                    self._clock_bad.add(node)
                if flipped or worth_logging(self.clock_refused):
                    log.warning(
                        "camera node %s: clock reply %.3f s from this box's clock: "
                        "refused; its cameras count as stale",
                        node,
                        t_node - back,
                        extra=fields(node=node),
                    )
                continue
            with self._lock:
                q = self._clock.setdefault(node, deque(maxlen=CLOCK_SAMPLES))
                q.append((sent, t_node, back))
                offset, _ = clock_offset(list(q))
            bad = abs(offset) > self.max_offset_s
            with self._lock:
                flipped = bad != (node in self._clock_bad)
                if flipped:
                    (self._clock_bad.add if bad else self._clock_bad.discard)(node)
            if flipped:
                log.log(
                    logging.WARNING if bad else logging.INFO,
                    "camera node %s: clock offset %.1f ms (%s %.0f ms)",
                    node,
                    offset * 1e3,
                    "over" if bad else "back within",
                    self.max_offset_s * 1e3,
                    extra=fields(node=node),
                )

    def describe(self) -> dict[str, Any]:
        """Per node: clock offset and round trip (ms), whether within the limit, its cameras."""
        with self._lock:
            nodes: dict[str, Any] = {}
            for node, q in self._clock.items():
                offset, rtt = clock_offset(list(q))
                nodes[node] = {
                    "clock_offset_ms": round(offset * 1e3, 3),
                    "round_trip_ms": round(rtt * 1e3, 3),
                    "clock_ok": abs(offset) <= self.max_offset_s,
                    "cameras": sorted(c for c, n in self._node_of.items() if n == node),
                }
            refused_by: dict[str, dict[str, int]] = {}
            for (camera, reason), n in sorted(self.refused_by.items()):
                refused_by.setdefault(camera, {})[reason] = n
            return {
                "nodes": nodes,
                "rejected": dict(self.rejected),
                "refused_by": refused_by,
                "two_writers": sorted(self._doubts(self._wall())),
            }
