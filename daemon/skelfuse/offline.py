"""Offline fusion of a recording: observations in, fused frames out, as fast as it can."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO

from skelfuse.config import CellConfig
from skelfuse.errors import InputError
from skelfuse.fusion.fuser import Fuser
from skelfuse.fusion.params import Mode, preset
from skelfuse.observation import fused_to_dict, read_observations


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
    for obs in read_observations(src, source_name, names):
        frame = fuser.push(obs)
        write(dumps(fused_to_dict(frame)))
        write("\n")
        lines += 1
        valid += frame.valid
    return FuseStats(lines, valid, time.perf_counter() - start)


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
