"""Whether the daemon can vouch for what it sees, and the state it reports.

Until the safety-zone work lands there are no zones: the state is UNKNOWN whenever the
daemon cannot vouch (start-up, no calibration, every camera stale, no valid skeleton, an
internal error) and CLEAR otherwise. It never says CLEAR on doubt.
"""
