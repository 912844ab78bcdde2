"""Seeing the cell: the people, zones, robot and cameras in Foxglove, live from the cell's
Zenoh keys (``skelfuse view``) or offline from a recording (``skelfuse fuse --mcap``).

``scene`` draws (pure), ``writer`` owns the channels, ``live`` is the viewer process. The
view only reads: it never publishes on the cell's keys (docs/viewing.md).
"""
