"""The one safety chain: observations, robot states and operator commands in, the verdict out.

The daemon, ``skelfuse fuse`` and ``skelfuse bench safety`` all call this and nothing else,
so "zero false CLEAR" is a figure of the code that runs in the cell. It owns:

- the **camera monitor** (stale, frozen, blind and crowded cameras), the **fuser**, the
  **judge** with its flags (latches, lost-inside memory), the **reset verifier**, the
  latest **robot state** and the person's measured speed;
- the **not-a-safety-source** rule (a cell with RGB-only cameras is UNKNOWN throughout);
- the **bounds on time and values**: a frame stamped further ahead of the fusion clock than
  ``[daemon] max_clock_offset_ms`` plus one fusion tick is refused, as is a joint outside
  ``[cell] bounds`` or a fused link length outside (0, 1.5) m; a refused input never
  reaches the fuser or the monitor (so a camera that keeps sending them goes stale);
- **internal errors**: a handler that raised makes every zone UNKNOWN for ``hold_ms``
  after its last failure.

Two clocks: ``now`` is the observations' clock (Unix seconds: ages and staleness) and
``mono`` a monotonic one (holds and the flag machine). Offline both are recording time.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from skelfuse.config import CellConfig
from skelfuse.credentials import read_secret_file
from skelfuse.fusion.crowd import CrowdFuser, FusedPerson, no_frame
from skelfuse.fusion.fuser import Fuser
from skelfuse.jsonin import PayloadError, quote
from skelfuse.logs import fields, worth_logging
from skelfuse.monitoring import CameraMonitor, CameraState
from skelfuse.observation import FusedFrame, Observation
from skelfuse.safety.assessment import Assessment
from skelfuse.safety.commands import CommandVerifier
from skelfuse.safety.judge import SafetyJudge, SafetyReport, gather_facts
from skelfuse.safety.robot import RobotState, parse_robot_state, static_robot
from skelfuse.skeleton import N_JOINTS, Joint

log = logging.getLogger("skelfuse.safety")

NOT_A_SAFETY_SOURCE = "video/frames cameras are not a safety source (no depth)"
"""The reason of every verdict in a cell with RGB-only cameras (no depth to vouch with)."""
MAX_LINK_LENGTH_M = 1.5
"""A fused link longer than this is not a person's (every human link is shorter)."""
DOUBLE_VIEW_S = 1.0
"""Two people no camera sees together, within a metre of each other for this long: one
person seen twice by cameras that disagree (a moved camera) is as likely, so every zone is
UNKNOWN; before that only the zones near them are (they count as ambiguous)."""


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the outputs say about one instant."""

    assessment: Assessment
    report: SafetyReport


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """What became of an operator's command (``last_command`` in the status)."""

    kind: str
    name: str
    t: float | None
    accepted: bool
    reason: str
    """``ok`` or one of :data:`skelfuse.safety.commands.REASONS`."""
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "name": self.name,
            "t": self.t,
            "accepted": self.accepted,
            "reason": self.reason,
        }


def reset_verifier(cfg: CellConfig) -> CommandVerifier:
    """The verifier of ``[safety] command_secret_file`` (FatalError when unreadable, or when
    group- or world-readable: a secret others can read is no secret). The deprecated
    ``reset_secret_file`` is still read and only warned about."""
    path = cfg.safety.secret_file
    if path is None:
        return CommandVerifier(None, cfg.name)
    legacy = cfg.safety.command_secret_file is None
    key = "reset_secret_file" if legacy else "command_secret_file"
    secret, readable = read_secret_file(path, f"safety.{key}", strict=not legacy)
    if legacy:
        log.warning(
            "safety.reset_secret_file is deprecated: name it command_secret_file "
            "(it signs zone-set switches too)%s",
            f"; {readable}" if readable else "",
        )
    return CommandVerifier(secret, cfg.name)


def robot_secret(cfg: CellConfig) -> tuple[bytes, str] | None:
    """(secret, cell) of ``[robot] secret_file``: FatalError when unreadable, short, or
    readable by others."""
    path = cfg.safety.robot.secret_file
    if path is None:
        return None
    return read_secret_file(path, "robot.secret_file")[0], cfg.name


def _reason(why: str) -> str:
    """The reason code of a refusal by the judge or the flags."""
    for prefix, code in (
        ("latched", "latched"),
        ("lost-person", "lost-person"),
        ("no zone set", "unknown-set"),
        ("no zone", "unknown-zone"),
        ("zone", "not-clear"),
    ):
        if why.startswith(prefix):
            return "not-held" if "neither latched" in why else code
    return "refused"


class SafetyChain:
    """One cell's safety chain; not thread-safe (the fusion loop owns it)."""

    def __init__(self, cfg: CellConfig, fuser: Fuser | None = None) -> None:
        self.cfg = cfg
        self.fuser = fuser if fuser is not None else Fuser(cfg.camera_models(), cfg.fusion)
        self.crowd = CrowdFuser(cfg.camera_models(), self.fuser.params)
        """The people form's fusion (the fuser above takes single-form lines)."""
        self.monitor = self._monitor(cfg)
        self.judge = SafetyJudge(cfg.safety)
        self.resets = reset_verifier(cfg)
        self.robot: RobotState | None = None
        self.frame: FusedFrame | None = None
        self.refused: Counter[tuple[str, str]] = Counter()
        """Refused inputs per (source, kind): ``future``, ``out-of-bounds``, ``malformed``,
        ``too-large``, ``refused`` (a command that was understood but not allowed)."""
        self.last_refusal = ""
        """Why the latest refused input was refused."""
        self.last_command: CommandOutcome | None = None
        self.errors: Counter[str] = Counter()
        """Exceptions per handler."""
        self._error: tuple[str, float] | None = None
        """(handler, monotonic time) of the last internal error."""
        self._human_speed = 0.0
        self._single: FusedFrame | None = None
        """The single form's newest fused frame (None: no single-form line yet)."""
        self._speeds: dict[int, float] = {}
        """Measured speed (fastest joint, m/s) of each person of the people form, by id."""
        self._derive(cfg)

    def _derive(self, cfg: CellConfig) -> None:
        self._robot_secret = robot_secret(cfg)
        rgb_only = any(c.source in ("video", "frames") for c in cfg.cameras)
        self._cannot_vouch = NOT_A_SAFETY_SOURCE if rgb_only else None
        self._uncalibrated = calibration_problem(cfg)
        self.future_s = cfg.future_limit_s
        self._to_world = {c.name: c.to_world for c in cfg.cameras}

    @staticmethod
    def _monitor(cfg: CellConfig) -> CameraMonitor:
        return CameraMonitor(
            [c.name for c in cfg.cameras],
            cfg.fusion.staleness_s,
            min_depth_valid=cfg.safety.min_depth_valid,
        )

    # --- refusals and failures -----------------------------------------------------------
    def refuse(self, source: str, kind: str, why: str) -> str:
        """Count and log a refused input (each of the first ten per source and kind, then the
        100th, 200th, ...; payloads quoted to at most 200 characters)."""
        self.refused[(source, kind)] += 1
        self.last_refusal = why
        n = self.refused[(source, kind)]
        if n <= 10 or worth_logging(n):  # every one of the first ten, then rate-limited
            log.warning(
                "%s refused (%s, %d so far): %s",
                source,
                kind,
                n,
                why[:400],
                extra=fields(source=source, refusal=kind),
            )
        return why

    def failed(self, handler: str, mono: float, error: BaseException) -> None:
        """A handler raised: every zone UNKNOWN (``internal error: HANDLER``) until
        ``hold_ms`` after the last such failure."""
        self.errors[handler] += 1
        self._error = (handler, mono)
        if worth_logging(self.errors[handler]):
            log.error(
                "internal error in %s (%d so far): %s",
                handler,
                self.errors[handler],
                quote(f"{type(error).__name__}: {error}"),
                exc_info=error,
            )

    def internal_error(self, mono: float) -> str | None:
        if self._error is None:
            return None
        handler, at = self._error
        if mono - at >= self.cfg.safety.hold_s and mono >= at:
            self._error = None
            return None
        return handler

    def refused_by_source(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        for (source, kind), n in sorted(self.refused.items()):
            out.setdefault(source, {})[kind] = n
        return out

    # --- inputs --------------------------------------------------------------------------
    def observe(
        self, obs: Observation, now: float, arrived: float | None = None
    ) -> FusedFrame | None:
        """One camera frame: checked, fused and monitored; None when it was refused.

        ``now`` is the fusion clock (Unix seconds) when the frame is handled, ``arrived``
        (default ``now``) when it reached the box, for the latency figures.
        """
        camera = f"camera {obs.camera}"
        if obs.camera not in self._to_world:
            self.refuse(camera, "malformed", "field 'camera': not a camera of this cell")
            return None
        if obs.joints.shape != (N_JOINTS, 3) or not math.isfinite(obs.t):
            self.refuse(
                camera,
                "malformed",
                f"joints of shape {obs.joints.shape} at t "
                f"{obs.t}: expected ({N_JOINTS}, 3) at a finite time",
            )
            return None
        ahead = obs.t - now
        if ahead > self.future_s:
            self.refuse(
                camera,
                "future",
                f"field 't': {obs.t:.3f} is {ahead:.3f} s ahead of "
                f"the fusion clock (limit {self.future_s * 1e3:.0f} ms)",
            )
            return None
        to_world = self._to_world[obs.camera]
        people = [("", obs.joints)]  # every person a line lists is held to the cell bounds
        if obs.people is not None:
            people = [(f"people[{i}].", p.joints) for i, p in enumerate(obs.people)]
        for prefix, joints in people:
            world = _to_world(to_world, joints)
            out = self.cfg.bounds.outside(world)
            if out.any():
                j = Joint(int(np.flatnonzero(out)[0]))
                self.refuse(
                    camera,
                    "out-of-bounds",
                    f"field '{prefix}joints.{j.key}': expected "
                    f"{self.cfg.bounds.describe()}, got {world[j].round(3).tolist()} "
                    "(world)",
                )
                return None
        if obs.people is None:
            frame = self._single = self._checked(self.fuser.push(obs))
            if frame.valid:
                self._human_speed = measured_speed(frame)
        else:
            frame = self._people(obs)
        self.frame = frame
        self.monitor.frame(
            obs.camera,
            obs.t,
            now if arrived is None else arrived,
            obs.joints,
            obs.depth_valid,
            obs.persons if obs.people is None else None,  # the people form says who is who
        )
        return frame

    def _checked(self, frame: FusedFrame, who: str = "") -> FusedFrame:
        """A fused frame whose link lengths are no person's is refused (made invalid)."""
        if frame.valid and not _lengths_ok(frame.lengths):
            self.refuse(
                "fusion",
                "out-of-bounds",
                f"fused link lengths{who} outside (0, "
                f"{MAX_LINK_LENGTH_M}) m: {quote(frame.lengths.round(3).tolist())}",
            )
            return replace(frame, valid=False)
        return frame

    def _people(self, obs: Observation) -> FusedFrame:
        """A people-form line through the crowd fusion: every person's frame checked,
        their speeds measured; returns the confirmed valid person with the lowest id."""
        primary: FusedFrame | None = None
        speeds: dict[int, float] = {}
        for person in self.crowd.push(obs):
            frame = self._checked(person.frame, f" of person {person.id}")
            if frame is not person.frame:
                self.crowd.invalidate(person.id)
            if not frame.valid:
                continue
            speeds[person.id] = measured_speed(frame)
            if primary is None and person.state == "confirmed":
                primary = frame
        self._speeds = speeds
        return primary if primary is not None else no_frame(obs.t)

    def persons(self, now: float) -> tuple[FusedPerson, ...]:
        """Everybody the fusion follows at ``now``: the single form's person (id 0) while
        single-form lines come, then every track of the people form."""
        out: list[FusedPerson] = []
        if self._single is not None:
            since = now - self.cfg.fusion.staleness_s
            views = {
                n: v for n, v in self.fuser.camera_views(since).items() if np.isfinite(v).any()
            }
            out.append(FusedPerson(0, "confirmed", self._single, views))
        out.extend(self.crowd.persons(now))
        return tuple(out)

    def robot_message(self, payload: str | bytes, now: float) -> str | None:
        """A ``robot/state`` message: None when taken, else why it was refused."""
        try:
            state = parse_robot_state(payload, "robot state", self.cfg.bounds, self._robot_secret)
        except PayloadError as e:
            return self.refuse("robot state", e.kind, str(e))
        if self._robot_secret is not None and self.robot is not None and state.t <= self.robot.t:
            return self.refuse(
                "robot state",
                "replay",
                f"field 't': {state.t:.3f} is not "
                f"after the last accepted state's {self.robot.t:.3f}",
            )
        return self.robot_state(state, now)

    def robot_state(self, state: RobotState, now: float) -> str | None:
        """A parsed robot state (the bench's simulated robot too): time-checked, then taken."""
        if state.t - now > self.future_s:
            return self.refuse(
                "robot state",
                "future",
                f"field 't': {state.t:.3f} is {state.t - now:.3f} s ahead of the fusion clock",
            )
        self.robot = state
        return None

    def _outcome(
        self, kind: str, name: str, t: float | None, reason: str, detail: str = ""
    ) -> CommandOutcome:
        out = CommandOutcome(kind, name, t, reason == "ok", reason, detail)
        self.last_command = out
        if not out.accepted:
            source = "reset" if kind == "reset" else "zone set"
            what = f"zone {quote(name)}" if kind == "reset" else f"switch to {quote(name)}"
            self.refuse(source, "refused", f"{what}: {reason}: {detail}")
        return out

    def reset_message(self, payload: str | bytes, now: float) -> CommandOutcome:
        """An operator's signed reset of a latched or lost-inside zone."""
        c = self.resets.check("reset", payload, now)
        if c.reason != "ok":
            return self._outcome("reset", c.name, c.t, c.reason, c.detail)
        why = self.judge.reset(c.name)
        if why is not None:
            return self._outcome("reset", c.name, c.t, _reason(why), why)
        return self._outcome("reset", c.name, c.t, "ok")

    def zone_set_message(self, payload: str | bytes, now: float = 0.0) -> CommandOutcome:
        """A zone-set switch: a signed command (``[safety] zone_set_switch = "signed"``, the
        default), a plain name (``"unsigned"``: unsafe) or none at all (``"off"``)."""
        mode = self.cfg.safety.zone_set_switch
        signed = payload[:1] in (b"{", "{")
        if mode == "off":
            return self._outcome(
                "zone-set",
                _plain_name(payload) if not signed else "",
                None,
                "off",
                '[safety] zone_set_switch = "off"',
            )
        if signed:
            c = self.resets.check("zone-set", payload, now)
            if c.reason != "ok":
                return self._outcome("zone-set", c.name, c.t, c.reason, c.detail)
            name, t = c.name, c.t
        elif mode == "signed":
            return self._outcome(
                "zone-set",
                _plain_name(payload),
                None,
                "unsigned",
                "a plain name; this cell takes signed switches only",
            )
        else:
            name, t = _plain_name(payload), None
        why = self.judge.set_zone_set(name)
        if why is not None:
            return self._outcome("zone-set", name, t, _reason(why), why)
        return self._outcome("zone-set", name, t, "ok")

    def reconfigure(self, new: CellConfig, restart_fusion: bool) -> str | None:
        """Take a reloaded config, keeping the safety memory; None when done, else why the
        reload is refused (nothing changed then). ``restart_fusion``: new cameras or
        fusion settings, so the fuser and the camera monitor start again."""
        judge = self.judge.reconfigured(new.safety)
        if isinstance(judge, str):
            return judge
        resets = reset_verifier(new)
        self.judge, self.resets, self.cfg = judge, resets, new
        if restart_fusion:
            self.fuser = Fuser(new.camera_models(), new.fusion)
            self.crowd = CrowdFuser(new.camera_models(), new.fusion, self.crowd.tracker.next_id)
            self.monitor = self._monitor(new)
            self.frame, self._human_speed = None, 0.0
            self._single, self._speeds = None, {}
        if not new.safety.robot.enabled:
            self.robot = None
        self._derive(new)
        return None

    # --- the verdict ---------------------------------------------------------------------
    def verdict(
        self,
        now: float,
        mono: float,
        unusable: dict[str, CameraState] | None = None,
        source_error: str | None = None,
        doubts: dict[str, str] | None = None,
    ) -> Verdict:
        """Assess and judge this instant afresh (advances the flags' clock to ``mono``).

        ``unusable``: cameras the source itself cannot vouch for (lost, reconnecting, a
        node whose clock is off); ``source_error``: a source's thread stopped; ``doubts``:
        cameras the source distrusts (two writers), which make the whole cell UNKNOWN.
        """
        robot_cfg = self.cfg.safety.robot
        robot = static_robot(robot_cfg, now) if robot_cfg.source == "static" else self.robot
        handler = self.internal_error(mono)
        error = source_error or handler
        single = self._single
        beside = self.crowd.t > -math.inf  # beside the people form it counts while seen
        if beside and not self.fuser.camera_views(now - self.cfg.fusion.staleness_s):
            single = None
        facts = gather_facts(
            now,
            self.fuser,
            single,
            self.monitor.last_t(unusable),
            self.cfg.fusion.staleness_s,
            robot,
            self._human_speed,
            error,
            self.monitor.crowded(now),
            self._cannot_vouch or _doubt(doubts),
            mono,
            self._uncalibrated,
            self.crowd.persons(now),
            self._speeds,
            self._crowd_doubt(now),
            self.cfg.safety.body.approach_speed_m_s,
            self.crowd.strays(now),
        )
        return Verdict(facts.assessment, self.judge.judge(facts))

    def _crowd_doubt(self, now: float) -> str | None:
        """Too many people, or two tracks that may be one person seen twice for a second."""
        crowd = self.crowd
        return crowd.crowded(now, self.cfg.fusion.max_people) or crowd.doubled(now, DOUBLE_VIEW_S)


def measured_speed(frame: FusedFrame) -> float:
    """A person's measured speed for S_p (m/s): their fused skeleton's fastest joint over
    the last 0.2 s (:class:`~skelfuse.fusion.pace.PaceMeter`; frame to frame, 7-33 ms
    apart, the fused joints' jitter read as up to 2 m/s while standing still); 0 where not
    known, so that the ISO 13855 speeds apply."""
    return frame.speed_m_s if math.isfinite(frame.speed_m_s) else 0.0


def calibration_problem(cfg: CellConfig) -> str | None:
    """Why the cameras' extrinsics cannot be trusted: a camera whose recorded calibration
    residual is over ``[safety] max_calibration_residual_m`` (None: every camera within,
    or with no record, which counts as the integrator's own measurement)."""
    limit = cfg.safety.max_calibration_residual_m
    over = [
        f"camera {c.name}: calibration residual {r:.3f} m over {limit:.3f} m"
        for c in cfg.cameras
        if (r := c.calibration_residual_m) is not None and r > limit
    ]
    return "; ".join(over) or None


def _doubt(doubts: dict[str, str] | None) -> str | None:
    """The reason to say UNKNOWN for the distrusted cameras (None: none)."""
    if not doubts:
        return None
    return "; ".join(f"camera {c}: {why}" for c, why in sorted(doubts.items()))


def _plain_name(payload: str | bytes) -> str:
    """A plain-text zone-set name (at most 64 characters shown, never raised)."""
    if isinstance(payload, bytes):
        payload = payload[:256].decode("utf-8", "replace")
    return payload.strip()[:64]


def _to_world(to_world: Any, joints: Any) -> Any:
    return joints @ to_world[:3, :3].T + to_world[:3, 3]


def _lengths_ok(lengths: Any) -> bool:
    """Fused link lengths in (0, MAX_LINK_LENGTH_M) where known (NaN: not captured)."""
    return not bool(((lengths <= 0.0) | (lengths >= MAX_LINK_LENGTH_M)).any())
