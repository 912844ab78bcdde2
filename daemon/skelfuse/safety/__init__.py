"""Whether the daemon can vouch for what it sees, and what each zone and the cell say.

One chain (``chain.py``) for the daemon, ``skelfuse fuse`` and the safety benchmark: the
camera monitor, the fuser, the assessment (``assessment.py``: can it vouch at all), the
judge (``judge.py``: zones, body capsules, separation), the flags that hold and latch
(``flags.py``), signed commands (``commands.py``) and robot states (``robot.py``). Every
output says UNKNOWN (STOP to the PLC) whenever the daemon cannot vouch: start-up, a
calibration over its limit, every camera stale, no valid skeleton, an internal error, two
writers of a camera. It never says CLEAR on doubt. ``states.py`` spells the states and
status bits the telegram carries.
"""
