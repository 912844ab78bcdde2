"""The person as capsules along the fused links, inflated by what the data cannot vouch for.

Tracked joints stop at the wrists, the shoulder midpoint and the hips, so the body is
completed from anthropometry: a hand beyond each wrist along its forearm, a head above the
shoulder midpoint along the spine, and each leg as a capsule from its hip straight down to
the floor (no leg joints are tracked; a leg capsule's margin is at least a walking
stride's reach past it, :attr:`BodyModel.stride_margin_m`).

Default radii are rounded up from 95th-percentile adult dimensions (ISO 7250-1 /
DIN 33402-2: chest depth about 0.28 m, upper arm circumference 0.35 m, forearm 0.30 m,
head breadth 0.16 m and length 0.20 m, thigh circumference 0.65 m, hand length 0.19 m).

Each capsule is inflated by the larger margin of its two end joints (issue
"availability"): a joint's margin is its fused radius (the fuser's bound on its error
plus the approach speed times the age of its own data) and never less than the lower
bound of :func:`uncertainty_margin` (the base margin, the approach speed times the data
age, the degraded margin while a camera is missing, the flat margin per extrapolated
link on the joint's chain where configured).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.skeleton import JOINT_SPEED_M_S, N_JOINTS, Joint

F64 = NDArray[np.float64]

APPROACH_SPEED_M_S = JOINT_SPEED_M_S
"""ISO 13855 approach speed of a hand or arm (2.0 m/s; the walking-body value is 1.6)."""

LARGE_ADULT_LINKS_M: F64 = np.array([0.30, 0.30, 0.22, 0.22, 0.40, 0.33, 0.40, 0.33])
"""Link lengths (m, link order) at least a 99th-percentile adult's (DIN 33402-2 and
ISO 7250-1: shoulder-elbow about 0.39 m, elbow-wrist 0.30 m, half the biacromial breadth
0.22 m, pelvis to shoulders 0.55 m): how far an unseen part may reach from the last joint
seen of a person whose lengths are not captured yet."""
LARGE_ADULT_LINKS_M.setflags(write=False)
LARGE_ADULT_HALF_HIP_M = 0.2
"""From the pelvis to a hip joint, at least a large adult's (hip breadth about 0.4 m)."""


@dataclass(frozen=True, slots=True)
class BodyModel:
    """``[safety.body]``: radii (m) and the parts beyond the tracked joints."""

    torso_radius_m: float = 0.16
    upper_arm_radius_m: float = 0.06
    forearm_radius_m: float = 0.05
    hand_radius_m: float = 0.06
    hand_length_m: float = 0.20
    """From the wrist to the fingertips, the capsule's round end included (the hand's
    capsule runs ``hand_length_m - hand_radius_m`` along the forearm)."""
    head_radius_m: float = 0.12
    head_height_m: float = 0.32
    """From the shoulder midpoint to the centre of the head's top sphere (neck and head):
    the head reaches ``head_height_m + head_radius_m`` above the shoulder midpoint."""
    leg_radius_m: float = 0.12
    stride_margin_m: float = 0.32
    """The least margin of a leg capsule (the legs are not tracked): a walking stride puts
    the ankle up to 0.38 m ahead of or behind the hip (CMU 02_01, a walk), which with the
    shank's 0.055 m lies 0.32 m past the straight 0.12 m leg. A fused hip's radius is
    larger in most frames; a person placed by one camera's view has only the base margin."""
    base_margin_m: float = 0.05
    """The least margin of every joint, always (fusion error: the improved mode's wrist
    error is about 5 cm mean on the benchmark); a fused joint's own radius is used where
    larger."""
    extrapolated_link_margin_m: float = 0.0
    """Where set, the least margin of a joint grows by this for every extrapolated link on
    its chain (before issue "availability" every extrapolated link of the frame added 0.10
    m to every joint; a fused joint's radius now grows with its own links' age)."""
    degraded_margin_m: float = 0.05
    """Added while a configured camera is missing (fewer views, more error)."""
    approach_speed_m_s: float = APPROACH_SPEED_M_S


def uncertainty_margin(
    body: BodyModel, data_age_s: float, extrapolated_links: int | F64, degraded: bool
) -> float | F64:
    """The least margin (m) of a joint: per joint where ``extrapolated_links`` is an array
    (the extrapolated links on each joint's chain), else one for the whole body."""
    return (
        body.base_margin_m
        + body.approach_speed_m_s * max(data_age_s, 0.0)
        + body.extrapolated_link_margin_m * extrapolated_links
        + (body.degraded_margin_m if degraded else 0.0)
    )


def joint_margins(lower: float | F64, radius: F64 | None = None) -> F64:
    """``(J,)`` each joint's margin: its radius, never under ``lower``; no radii at all:
    ``lower``. A joint whose radius is NaN among known ones has an unbounded margin (its
    data age is not in ``lower`` then): whatever it ends reaches every zone."""
    floor = np.broadcast_to(np.asarray(lower, dtype=np.float64), (N_JOINTS,))
    if radius is None:
        return floor.copy()
    out: F64 = np.maximum(np.where(np.isnan(radius), np.inf, radius), floor)
    return out


_J = Joint


_LEG_SEGMENTS = np.array([False] * 4 + [False, False, False, False, True] * 2)
"""Which of :func:`person_capsules`' segments are legs (hip straight down to the floor)."""


def person_capsules(
    joints: F64,
    body: BodyModel,
    margin_m: float | F64,
    reach: tuple[NDArray[np.intp], F64] | None = None,
) -> tuple[F64, F64, F64]:
    """Fused world joints ``(J, 3)`` -> capsules ``(a, b, radius)``: ``(C, 3)``, ``(C, 3)``,
    ``(C,)``, every radius inflated by ``margin_m`` (one for all, or ``(J,)`` per joint:
    a capsule by the larger of its two end joints'), a leg's by at least the stride's
    reach (:attr:`BodyModel.stride_margin_m`, even at ``margin_m`` 0: it is the body's
    extent, not the data's doubt). Capsules with an unseen end are left
    out (a valid fused frame has every joint). ``reach`` (:meth:`FusedFrame.reach`): a
    capsule ending at a joint the frame only bounds becomes a ball round that joint's
    anchor, as large as the chain from there plus the part beyond the joint (hand, head);
    a leg whose hip is only bounded, a capsule from the anchor straight down to the floor
    as thick as that bound (a straight leg below any place of the hip lies in it)."""
    j = joints
    # (proximal point, distal point, radius, distal joint, length beyond the distal joint)
    segs: list[tuple[F64, F64, float, int, float]] = [
        (j[_J.PELVIS], j[_J.SPINE], body.torso_radius_m, _J.SPINE, 0.0),
        (j[_J.SPINE], j[_J.SHOULDER_MID], body.torso_radius_m, _J.SHOULDER_MID, 0.0),
        (j[_J.LEFT_HIP], j[_J.RIGHT_HIP], body.torso_radius_m, _J.RIGHT_HIP, 0.0),
    ]
    proximal = [_J.PELVIS, _J.SPINE, _J.LEFT_HIP, _J.SHOULDER_MID]
    up = j[_J.SHOULDER_MID] - j[_J.PELVIS]
    n = np.linalg.norm(up)
    up = up / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])
    head = body.head_height_m
    segs.append(
        (
            j[_J.SHOULDER_MID],
            j[_J.SHOULDER_MID] + head * up,
            body.head_radius_m,
            _J.SHOULDER_MID,
            head,
        )
    )
    for sh, el, wr, hip in (
        (_J.LEFT_SHOULDER, _J.LEFT_ELBOW, _J.LEFT_WRIST, _J.LEFT_HIP),
        (_J.RIGHT_SHOULDER, _J.RIGHT_ELBOW, _J.RIGHT_WRIST, _J.RIGHT_HIP),
    ):
        proximal += [_J.SHOULDER_MID, sh, el, wr, hip]
        segs.append((j[_J.SHOULDER_MID], j[sh], body.upper_arm_radius_m, sh, 0.0))
        segs.append((j[sh], j[el], body.upper_arm_radius_m, el, 0.0))
        segs.append((j[el], j[wr], body.forearm_radius_m, wr, 0.0))
        fore = j[wr] - j[el]
        fl = np.linalg.norm(fore)
        hand = max(body.hand_length_m - body.hand_radius_m, 0.0)  # the fingertips at length
        if np.isfinite(fl) and fl > 1e-6:
            segs.append((j[wr], j[wr] + hand * fore / fl, body.hand_radius_m, wr, hand))
        else:  # no direction for the hand: a ball of the hand's length round the wrist
            segs.append((j[wr], j[wr], body.hand_radius_m + hand, wr, 0.0))
        foot = j[hip].copy()
        foot[2] = 0.0
        segs.append((j[hip], foot, body.leg_radius_m, hip, 0.0))
    a = np.array([s[0] for s in segs])
    b = np.array([s[1] for s in segs])
    distal = np.array([s[3] for s in segs])
    per_joint = np.ndim(margin_m) > 0
    m = np.broadcast_to(np.asarray(margin_m, dtype=np.float64), (N_JOINTS,))
    margin = np.maximum(m[proximal], m[distal])
    if reach is not None:
        anchor, radius = reach
        bounded = anchor[distal] != distal
        prox = np.array(proximal)
        if bounded.any():
            # Each end lies in a ball round its anchor (the anchor's margin, as far as the
            # links between reach); the capsule between the two balls' centres, as thick
            # as the larger, holds every segment from one ball to the other. Where both
            # ends share an anchor (the chain beyond a stale link) it is one ball.
            d, pr = distal[bounded], prox[bounded]
            beyond = np.array([s[4] for s in segs])[bounded]
            a[bounded] = j[anchor[pr]]
            centre = j[anchor[d]]
            legs = _LEG_SEGMENTS[bounded]
            b[bounded] = np.where(legs[:, None], centre * [1.0, 1.0, 0.0], centre)
            margin[bounded] = np.maximum(
                m[anchor[pr]] + radius[pr], m[anchor[d]] + radius[d] + beyond
            )
        # A capsule from a bounded joint to one vouched for (a seen wrist beyond a hidden
        # elbow): from the bound's centre, as thick as the bound (its convex hull with
        # the vouched end lies in it).
        half = (anchor[prox] != prox) & ~bounded
        if half.any():
            a[half] = j[anchor[prox[half]]]
            if per_joint:
                margin[half] = np.maximum(m[anchor[prox[half]]], m[distal[half]])
            margin[half] += radius[prox[half]]
    margin[_LEG_SEGMENTS] = np.maximum(margin[_LEG_SEGMENTS], body.stride_margin_m)
    r = np.array([s[2] for s in segs]) + margin
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    return a[ok], b[ok], r[ok]
