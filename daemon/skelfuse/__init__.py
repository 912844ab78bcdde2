"""skelfuse: fuse several depth cameras' views of a person into one skeleton.

A joint's path through the package, one stage per folder or module:

- ``sources``/``sim``   camera frames come in (the simulated cell lives in ``sim/``)
- ``safety``            whether the result can be vouched for (UNKNOWN on any doubt)
- ``outputs``           the PLC telegram and its serial line
- ``service``           the daemon loop that owns the state
- ``lifting``           pixel + depth + intrinsics -> 3D joints in the camera frame
- ``skeleton``          the joints and links (Table 1) and adapters from tracker layouts
- ``geometry``          quaternions, rigid transforms, calibration
- ``fusion``            link lengths, per-link selection and gates, filters, forward kinematics
- ``observation``       the recording / wire format of one camera frame and of one fused frame
- ``bench``             accuracy and speed benchmarks (tables, JSON, PNG)
- ``cli``               the ``skelfuse`` command

The core (``skeleton``, ``geometry``, ``fusion``, ``lifting``) is pure: numbers in,
numbers out, no I/O and no clocks.
"""

__version__ = "0.1.0"
