"""Fusion of per-camera skeletons into one (Sec. 2.3-2.6).

``kinematics`` (links <-> joints, Eqs. 10-15 and 19-20), ``lengths`` (nominal link-length
capture), ``filters`` (Butterworth and alpha-beta-gamma, Sec. 2.5), ``params`` (every
threshold, with the paper's defaults), ``fuser`` (the per-link selection of Fig. 6 and the
fused skeleton, in ``paper`` and ``improved`` modes).
"""
