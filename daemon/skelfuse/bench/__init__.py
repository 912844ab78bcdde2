"""Benchmarks: ``accuracy`` (the paper's tasks in the simulated cell) and ``speed``.

Each prints a table, writes JSON (and PNG plots where a picture says more) to a folder.
"""
