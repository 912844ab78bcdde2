"""The simulated work cell: a person and a 6-DOF arm as capsules, depth cameras, trackers.

``robot`` (arm kinematics fitted to the paper's Table 2), ``body`` (the person), ``bvh``
(real motion from BVH files), ``tasks`` (the paper's static and dynamic tasks, real-motion
clips), ``raycast`` (depth by ray casting, only the pixels that lifting reads),
``tracker`` (error models of the three tracker modes), ``cell`` (cameras and the run that
turns a task into observations with ground truth). Seeded and deterministic.
"""
