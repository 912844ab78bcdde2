"""JSON out on the per-frame paths (skeletons, zones, observations, status): compact, with
floats in their shortest round-trip form, NaN as null, numpy scalars as numbers.

orjson: about 13x faster than the standard library on a skeleton (3 us against 40 us,
measured here), which is a tenth of a frame's budget. Messages signed or digested byte for
byte (robot states, the config digest) keep ``json.dumps`` as their formats specify.
"""

from __future__ import annotations

from typing import Any

import orjson

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def dumps(obj: Any) -> str:
    """``obj`` as compact JSON text."""
    return orjson.dumps(obj, option=_OPTIONS).decode()


def dumpb(obj: Any) -> bytes:
    """``obj`` as compact JSON bytes (what a Zenoh put takes without a copy)."""
    return orjson.dumps(obj, option=_OPTIONS)
