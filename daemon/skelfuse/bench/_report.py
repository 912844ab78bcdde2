"""Small helpers the benchmarks share: progress lines, tables, JSON output, work spread
over processes."""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, TextIO, TypeVar

R = TypeVar("R")


class Progress:
    """A one-line progress display on stderr (plain lines when not a terminal)."""

    def __init__(self, label: str, total: int, stream: TextIO | None = None) -> None:
        self.label, self.total, self.done = label, total, 0
        self.stream = stream or sys.stderr
        self.start = time.monotonic()

    def step(self, what: str) -> None:
        self.done += 1
        elapsed = time.monotonic() - self.start
        self.stream.write(
            f"[{self.label}] {self.done}/{self.total} {what} ({elapsed:.1f} s elapsed)\n"
        )
        self.stream.flush()


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain-text table with aligned columns."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def default_jobs() -> int:
    """The cores this process may run on (``--jobs``' default)."""
    return len(os.sched_getaffinity(0))


def in_processes(
    fn: Callable[..., R],
    jobs: int,
    *args: Sequence[Any],
    done: Callable[[int, R], None] | None = None,
) -> list[R]:
    """``list(map(fn, *args))`` over ``jobs`` worker processes (``jobs`` 1: here, in this
    process); ``done(index, result)`` is called as each item finishes, in the order they
    finish (the progress lines of long work). For work whose result does not depend on
    where or beside what it runs (simulation and scoring, not timings); ``fn`` and its
    arguments must pickle. Workers are spawned, not forked: nothing of this process's
    threads or state goes with them."""
    items = list(zip(*args, strict=True))
    if jobs <= 1 or len(items) <= 1:
        here: list[R] = []
        for k, item in enumerate(items):
            here.append(fn(*item))
            if done is not None:
                done(k, here[-1])
        return here
    results: dict[int, R] = {}
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(min(jobs, len(items)), mp_context=context) as pool:
        futures = {pool.submit(fn, *item): k for k, item in enumerate(items)}
        for future in as_completed(futures):
            k = futures[future]
            results[k] = future.result()
            if done is not None:
                done(k, results[k])
    return [results[k] for k in range(len(items))]
