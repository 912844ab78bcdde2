"""Benchmarks' work spread over processes: the same results, in order, errors carried."""

from __future__ import annotations

import os

import numpy as np
import pytest

from skelfuse.bench._report import in_processes


def _draw(seed: int, n: int) -> tuple[int, float]:
    """A result that shows where it came from: the worker's pid and a seeded draw."""
    return os.getpid(), float(np.random.default_rng(seed).normal(size=n).sum())


def _fails(k: int) -> int:
    if k == 2:
        raise ValueError(f"item {k} is bad")
    return k


def test_work_in_two_processes_gives_what_one_gives_in_the_same_order():
    seeds, sizes = [5, 1, 9, 3, 7], [10, 200, 3, 50, 1]
    here = in_processes(_draw, 1, seeds, sizes)
    finished: list[int] = []
    spread = in_processes(_draw, 2, seeds, sizes, done=lambda k, _: finished.append(k))
    assert [v for _, v in spread] == [v for _, v in here]
    assert sorted(finished) == [0, 1, 2, 3, 4]  # each reported once, as it finished
    assert {pid for pid, _ in here} == {os.getpid()}
    assert os.getpid() not in {pid for pid, _ in spread}  # it did run elsewhere


def test_an_error_in_a_worker_reaches_the_caller():
    with pytest.raises(ValueError, match="item 2 is bad"):
        in_processes(_fails, 2, [0, 1, 2, 3])
