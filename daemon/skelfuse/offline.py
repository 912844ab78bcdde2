"""Offline fusion of a recording: observations in, fused frames out, as fast as it can.

With zones in the config, each line also carries the ``zones`` object of the Zenoh zones
message, judged exactly as the daemon judges, and like the daemon's heartbeat a line is
written at least every 50 ms of recording time: where no observation came for longer, a
heartbeat line (``{"t", "heartbeat": true, "zones"}``) shows the gap, UNKNOWN once the
cameras are stale.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from skelfuse import jsonout
from skelfuse.config import CellConfig
from skelfuse.errors import InputError
from skelfuse.fusion.crowd import no_frame, persons_to_list
from skelfuse.fusion.fuser import Fuser
from skelfuse.fusion.params import Mode, preset
from skelfuse.observation import fused_to_dict, read_observations
from skelfuse.safety.chain import SafetyChain

if TYPE_CHECKING:
    from skelfuse.view.writer import ViewWriter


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
    cfg: CellConfig,
    src: IO[str],
    dst: IO[str],
    source_name: str,
    mode: Mode | None = None,
    view: ViewWriter | None = None,
) -> FuseStats:
    """Fuse every observation of ``src`` (file order) and write one JSON line per input line.

    Every line goes through the daemon's :class:`~skelfuse.safety.chain.SafetyChain` on
    recording time: a refused observation (a joint outside ``[cell] bounds``) gives a line
    with ``"refused"`` (why) and the fused state unchanged. ``view``: each observation's
    raw joints and one scene per written line (heartbeats too) go there as well.
    """
    params = cfg.fusion if mode is None or mode == cfg.fusion.mode else preset(mode)
    if mode is not None and mode != cfg.fusion.mode:
        params = replace(params, lengths=cfg.fusion.lengths)
    chain = SafetyChain(cfg, Fuser(cfg.camera_models(), params))
    names = [c.name for c in cfg.cameras]
    start = time.perf_counter()
    lines = valid = 0
    write = dst.write
    dumps = jsonout.dumps
    zones = _OfflineZones(cfg, chain) if cfg.safety.zones else None
    for obs in read_observations(src, source_name, names):
        if zones is not None:
            for line in zones.heartbeats_until(obs.t):
                write(dumps(line))
                write("\n")
                lines += 1
                if view is not None:
                    view.fused_line(line)
        if view is not None:
            view.observation(obs)
        frame = chain.observe(obs, obs.t)
        if frame is None:
            shown = chain.frame if chain.frame is not None else no_frame(obs.t)
            out = {**fused_to_dict(replace(shown, t=obs.t)), "refused": chain.last_refusal}
        else:
            out = fused_to_dict(frame)
            valid += frame.valid
        out["persons"] = persons_to_list(
            chain.persons(obs.t), (frame, out) if frame is not None else None
        )
        if zones is not None:
            out["zones"] = zones.at(obs.t)
        write(dumps(out))
        write("\n")
        lines += 1
        if view is not None:
            view.fused_line(out)
    return FuseStats(lines, valid, time.perf_counter() - start)


class _OfflineZones:
    """The daemon's safety chain judged on recording time, with its 50 ms heartbeat."""

    def __init__(self, cfg: CellConfig, chain: SafetyChain) -> None:
        self.chain = chain
        self.seq = 0
        self.last_out = -math.inf
        self.heartbeat_s = cfg.daemon.heartbeat_ms / 1000.0

    def at(self, now: float) -> dict[str, Any]:
        """The zones message of the verdict at ``now`` (both clocks: recording time)."""
        report = self.chain.verdict(now, now).report
        body = {"seq": self.seq, "t": round(now, 6), **report.to_dict()}
        self.seq += 1
        self.last_out = now
        return body

    def heartbeats_until(self, t: float) -> Iterator[dict[str, Any]]:
        """Heartbeat lines for the gap before an observation captured at ``t``."""
        while math.isfinite(self.last_out) and t - self.last_out > self.heartbeat_s:
            hb = self.last_out + self.heartbeat_s
            yield {"t": round(hb, 6), "heartbeat": True, "zones": self.at(hb)}


def fuse_file(
    cfg: CellConfig, src: Path, dst: Path | None, mode: Mode | None, mcap: Path | None = None
) -> FuseStats:
    """``skelfuse fuse``: ``dst`` None writes to standard output; ``mcap``: also the view's
    channels for Foxglove (:mod:`skelfuse.view`). Both are written beside their names
    (``.part``) and renamed when the whole recording is fused: on an error neither is
    left behind."""
    try:
        fin = src.open()
    except OSError as e:
        raise InputError(str(src), f"cannot read: {e.strerror}") from None
    parts = [p.with_name(p.name + ".part") for p in (dst, mcap) if p is not None]
    try:
        with fin, contextlib.ExitStack() as stack:
            view = None
            if mcap is not None:
                import foxglove

                from skelfuse.view.writer import ViewWriter

                context = foxglove.Context()
                view = ViewWriter(cfg, context, recording_time=True)
                writer = foxglove.open_mcap(parts[-1], allow_overwrite=True, context=context)
                stack.callback(writer.close)
            fout = sys.stdout if dst is None else stack.enter_context(parts[0].open("w"))
            stats = fuse_stream(cfg, fin, fout, str(src), mode, view)
    except BaseException:
        for part in parts:
            part.unlink(missing_ok=True)
        raise
    for part, final in zip(parts, [p for p in (dst, mcap) if p is not None], strict=True):
        part.replace(final)
    return stats
