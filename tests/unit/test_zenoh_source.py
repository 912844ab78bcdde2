"""The zenoh source's clock check (NTP-style offset from round trips)."""

from __future__ import annotations

import pytest

from skelfuse.sources.zenoh_source import clock_offset


def test_clock_offset_takes_the_shortest_round_trip():
    # (sent, node time, back): the node's clock runs 5 ms ahead; queueing delays one reply
    samples = [(10.0, 10.0060, 10.002), (11.0, 11.0300, 11.040), (12.0, 12.0055, 12.001)]
    offset, rtt = clock_offset(samples)
    assert offset == pytest.approx(0.005, abs=1e-9)
    assert rtt == pytest.approx(0.001)
