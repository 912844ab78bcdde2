"""Offline fusion of a recording: observations in, fused frames out, as fast as it can.

With zones in the config, each line also carries the ``zones`` object of the Zenoh zones
message, judged exactly as the daemon judges, and like the daemon's heartbeat a line is
written at least every 50 ms of recording time: where no observation came for longer, a
heartbeat line (``{"t", "heartbeat": true, "zones"}``) shows the gap, UNKNOWN once the
cameras are stale.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

from skelfuse.config import CellConfig
from skelfuse.errors import InputError
from skelfuse.fusion.fuser import Fuser
from skelfuse.fusion.params import Mode, preset
from skelfuse.monitoring import CameraMonitor
from skelfuse.observation import FusedFrame, Observation, fused_to_dict, read_observations
from skelfuse.safety.judge import SafetyJudge, fastest_joint_speed, gather_facts
from skelfuse.safety.robot import static_robot


@dataclass(frozen=True, slots=True)
class FuseStats:
    """What a run of ``skelfuse fuse`` did."""

    lines: int
    valid: int
    seconds: float

    @property
    def frames_per_second(self) -> float:
        return self.lines / self.seconds if self.seconds > 0 else float("inf")


def fuse_stream(
    cfg: CellConfig, src: IO[str], dst: IO[str], source_name: str, mode: Mode | None = None
) -> FuseStats:
    """Fuse every observation of ``src`` (file order) and write one JSON line per input line."""
    params = cfg.fusion if mode is None or mode == cfg.fusion.mode else preset(mode)
    if mode is not None and mode != cfg.fusion.mode:
        params = replace(params, lengths=cfg.fusion.lengths)
    fuser = Fuser(cfg.camera_models(), params)
    names = [c.name for c in cfg.cameras]
    start = time.perf_counter()
    lines = valid = 0
    write = dst.write
    dumps = json.JSONEncoder(separators=(",", ":")).encode
    zones = _OfflineZones(cfg, fuser) if cfg.safety.zones else None
    for obs in read_observations(src, source_name, names):
        if zones is not None:
            for line in zones.heartbeats_until(obs.t):
                write(dumps(line))
                write("\n")
                lines += 1
        frame = fuser.push(obs)
        out = fused_to_dict(frame)
        if zones is not None:
            out["zones"] = zones.judge(obs, frame)
        write(dumps(out))
        write("\n")
        lines += 1
        valid += frame.valid
    return FuseStats(lines, valid, time.perf_counter() - start)


class _OfflineZones:
    """The daemon's safety judgement replayed on recording time."""

    def __init__(self, cfg: CellConfig, fuser: Fuser) -> None:
        self.cfg, self.fuser = cfg, fuser
        self.judge_ = SafetyJudge(cfg.safety)
        self.monitor = CameraMonitor([c.name for c in cfg.cameras], cfg.fusion.staleness_s,
                                     min_depth_valid=cfg.safety.min_depth_valid)  # fmt: skip
        self.frame: FusedFrame | None = None
        self.prev: tuple[float, Any] | None = None
        self.speed = 0.0
        self.seq = 0
        self.last_out = -math.inf
        self.heartbeat_s = cfg.daemon.heartbeat_ms / 1000.0

    def _zones(self, now: float) -> dict[str, Any]:
        robot = self.cfg.safety.robot
        state = static_robot(robot, now) if robot.source == "static" else None
        facts = gather_facts(now, self.fuser, self.frame, self.monitor.last_t(),
                             self.cfg.fusion.staleness_s, state, self.speed,
                             crowded=self.monitor.crowded(now))  # fmt: skip
        body = {"seq": self.seq, "t": round(now, 6), **self.judge_.judge(facts).to_dict()}
        self.seq += 1
        self.last_out = now
        return body

    def heartbeats_until(self, t: float) -> Iterator[dict[str, Any]]:
        """Heartbeat lines for the gap before an observation captured at ``t``."""
        while math.isfinite(self.last_out) and t - self.last_out > self.heartbeat_s:
            hb = self.last_out + self.heartbeat_s
            yield {"t": round(hb, 6), "heartbeat": True, "zones": self._zones(hb)}

    def judge(self, obs: Observation, frame: FusedFrame) -> dict[str, Any]:
        self.frame = frame
        self.monitor.frame(obs.camera, obs.t, obs.t, obs.joints, obs.depth_valid, obs.persons)
        if frame.valid:
            self.speed = fastest_joint_speed(self.prev, frame.t, frame.joints)
            self.prev = (frame.t, frame.joints)
        return self._zones(obs.t)


def fuse_file(cfg: CellConfig, src: Path, dst: Path | None, mode: Mode | None) -> FuseStats:
    """``skelfuse fuse``: ``dst`` None writes to standard output."""
    try:
        fin = src.open()
    except OSError as e:
        raise InputError(str(src), f"cannot read: {e.strerror}") from None
    with fin:
        if dst is None:
            return fuse_stream(cfg, fin, sys.stdout, str(src), mode)
        tmp = dst.with_name(dst.name + ".part")
        with tmp.open("w") as fout:
            stats = fuse_stream(cfg, fin, fout, str(src), mode)
        tmp.replace(dst)  # no half-written output file on error
        return stats
