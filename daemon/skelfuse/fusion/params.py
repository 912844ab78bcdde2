"""Every threshold of the fusion, with the paper's values as defaults, and the two modes."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from skelfuse.fusion.filters import decay_rate_from_step
from skelfuse.fusion.lengths import LengthCaptureParams

Mode = Literal["paper", "improved"]
MODES: tuple[Mode, ...] = ("paper", "improved")
DEFAULT_MODE: Mode = "improved"


@dataclass(frozen=True, slots=True)
class FusionParams:
    """Parameters of :class:`skelfuse.fusion.fuser.Fuser`; units in the field names."""

    mode: Mode = "paper"
    """Which preset these came from (informational)."""
    tick_hz: float = 30.0
    """Fixed fusion tick on which the filters run (the paper's cameras ran at 30 Hz)."""
    staleness_s: float = 0.100
    """A camera is used only if its newest frame is younger than this (Fig. 6)."""
    length_gate: float = 0.5
    """A link is a candidate only if |l_fused - l_camera| < length_gate * l_fused (Fig. 6)."""
    max_angle_rate_rad_s: float = 20.0
    """Gate on the rate of theta (Eq. 15) between a camera's successive frames."""
    max_axis_rate_per_s: float = 10.0
    """Gate on the axis quantity's rate between a camera's successive frames (1/s)."""
    axis_gate: Literal["vector_part", "axis_tip"] = "vector_part"
    """``axis_tip``: the paper's tip speed of the unit axis m (ill-defined for a link near
    its reference axis, where noise makes it explode); ``vector_part``: the rate of the
    quaternion's vector part sin(theta/2) m, which is m's tip speed scaled by sin(theta/2)
    and stays well-defined (it goes to 0) where m does not."""
    smoother: Literal["butterworth_abg", "adaptive"] = "butterworth_abg"
    """``butterworth_abg``: Sec. 2.5 (fixed cutoff, then alpha-beta-gamma); ``adaptive``: a
    speed-adaptive low-pass (less lag when moving, as much smoothing when still)."""
    adaptive_min_cutoff_hz: float = 1.0
    adaptive_speed_coeff: float = 5.0
    """Cutoff gain per unit of quaternion speed (1/s) for links."""
    adaptive_root_speed_coeff: float = 4.0
    """Cutoff gain per m/s of root speed."""
    adaptive_derivative_cutoff_hz: float = 1.0
    """Cutoff of the low-pass on the speed estimate that sets the cutoff: low, the filter
    opens late when motion starts; high, noise opens it."""
    adaptive_speed_floor: float = 0.0
    """Quaternion speed (1/s) that noise alone shows; only speed above it opens the filter."""
    adaptive_root_speed_floor: float = 0.0
    """Root speed (m/s) that noise alone shows."""
    adaptive_prefilter: bool = False
    """With ``adaptive``: keep the Butterworth stage in front (it blunts single-frame spikes)."""
    adaptive_links_only: bool = False
    """With ``adaptive``: the root keeps the alpha-beta-gamma filter, only the links adapt."""
    adaptive_root_only: bool = False
    """With ``adaptive``: links keep the alpha-beta-gamma filter, only the root adapts."""
    butterworth_order: int = 2
    butterworth_cutoff_ratio: float = 0.25
    """Cutoff as a fraction of the tick rate (Sec. 2.5)."""
    alpha: float = 0.5
    beta: float = 0.1
    gamma: float = 0.001
    decay_rate_per_s: float = decay_rate_from_step(0.3, 30.0)
    """Decay of velocity and acceleration per second: the paper's delta = 0.3 per 30 Hz step."""
    lengths: LengthCaptureParams = field(default_factory=LengthCaptureParams)
    lost_timeout_s: float = 2.0
    """Person unseen this long: forget the link lengths, capture again (may be someone else)."""
    max_people: int = 4
    """People-form lines: the most people followed at once; more in view makes every zone
    UNKNOWN (sources detect one more, so that it can be seen)."""
    confirm_frames: int = 3
    """People-form lines: frames that must see a newcomer before their track is confirmed
    (at once when two cameras see them)."""
    # --- improved mode ---------------------------------------------------------------
    root_from_all_joints: bool = False
    """Place the chain from every well-seen joint of every fresh camera (robust mean) instead
    of the pelvis of the camera with the smallest depth step (the paper's future work)."""
    outlier_gate_m: float = 0.0
    """Reject a camera's joint farther than this from the predicted skeleton when another
    camera agrees with the prediction (an occluder in front, a joint placed beside it);
    0 turns it off."""
    agree_angle_rad: float = 0.0
    """Two fresh cameras whose quaternions of a link lie within this angle agree on it: an
    agreed link passes the rate gates (fast real motion, seen alike from two sides, is not
    an outlier) and the looser ``length_gate_agreed``; 0 turns agreement off. An occluder's
    depth or a left/right swap is seen by one camera only, so it never agrees."""
    length_gate_agreed: float = 0.5
    """The length gate for an agreed link (with ``agree_angle_rad``)."""
    fused_rate_rad_s: float = 0.0
    """A candidate farther from the fused link than this rate allows since the link was last
    measured is left out unless another camera agrees with it: one camera's misread torso
    (while the other camera's is gated out) cannot yank the fused chain. The gate widens
    while the link is extrapolated, so it recovers; 0 turns it off. (A slower limit for the
    torso links than for the arms was tried: fewer spikes in one task, more lag in real
    motion.)"""
    mirror_gate: bool = False
    """A candidate beyond the fused rate gate's reach that lies nearer the fused link's
    left/right mirror than the link itself, while the same camera's mirror candidate does
    the same, is a swap, not fast motion, even where two cameras agree on it (two cameras
    that swapped left and right a frame apart agree on the other arm). Needs
    ``fused_rate_rad_s``."""
    lone_torso_rate_rad_s: float = 0.0
    """Where only one camera sees the person, the fused rate gate of the torso links (spine,
    neck) uses this slower rate: a trunk turns far slower than a forearm, and one camera's
    trunk misread at the edge of its view (a shoulder on the background) otherwise swings
    the whole chain once the link has been unmeasured a few ticks; 0 keeps
    ``fused_rate_rad_s``."""
    rates_from_accepted: bool = False
    """A camera's link also passes the rate gates when its step from that camera's last
    frame that passed them lies within the rates for the time since: one frame with a
    joint on the background (its pixel just off the body) then fails alone, instead of
    failing the good frame after it too, which left a link seen by one camera unmeasured
    for several ticks (and its radius growing at the approach speed)."""
    max_extrapolation_s: float = 0.0
    """The root, or every link, unmeasured for longer than this: the skeleton is not valid
    (the person left every view, or is at its edge where no camera places them) instead of
    drifting on extrapolation until ``lost_timeout_s``; a root measured after a longer gap
    restarts its filter (no drift carried over); 0 keeps the paper's behaviour."""
    newest_window_s: float = 0.0
    """Per link, only candidates captured within this of the newest one that passes the
    gates (an older frame of a moving link is behind by its age); 0 keeps every fresh one.
    Tried and left off: less lag in fast motion, more noise in still poses."""
    blend_angle_rad: float = 0.0
    """Average the candidates within this angle of the closest one instead of picking one;
    0 picks as in Fig. 6."""
    use_confidence: bool = False
    """Weight candidates and root estimates by the tracker's per-joint confidence."""
    min_confidence: float = 0.5
    """With ``use_confidence``: a joint under this confidence does not count towards the
    length capture, and is left out where another camera sees it with more."""
    pooled_capture: bool = False
    """Capture the link lengths from all cameras' per-link windows together when no camera
    alone sees every link well (a person standing still with a shoulder half hidden from
    one camera is otherwise never placed)."""
    root_filter: bool = False
    """Smooth the root position with the same alpha-beta-gamma filter as the links."""
    root_decay_rate_per_s: float = decay_rate_from_step(0.3, 30.0)
    """Decay of the root filter's velocity and acceleration per second (the paper's, as the
    links'). Improved: 1 /s, for a walking person keeps walking for the few ticks the root
    may be extrapolated; the paper's decay stops the root within a tenth of a second."""
    root_vote_radius_m: float = 0.10
    """Root votes farther than this from their weighted median are left out of the mean."""
    root_jump_gate_m: float = 0.0
    """Leave out a camera whose pelvis vote is farther than this from the predicted root
    (the root cannot jump); 0 turns it off."""
    root_max_speed_m_s: float = 2.0
    """The gate grows by this speed times the time since the last root measurement."""
    root_gate_timeout_s: float = 0.5
    """After this long without a root measurement every camera counts again (improved: 1.5
    s, so that a lone camera's skeleton shifted by the background's depth when the person
    comes back into view is not taken while the gate, growing at ``root_max_speed_m_s``,
    still knows better)."""
    root_sure_joints_only: bool = False
    """With ``use_confidence``: only joints of at least ``min_confidence`` vote for the
    root, even where no camera sees them surely: a lone camera's doubtful joints (hidden,
    reported beside an occluder, depth from the background) place no skeleton."""
    root_fresh_chains_only: bool = False
    """With ``root_from_all_joints``, where only one camera sees the person: a joint votes
    for the root only while every link between it and the pelvis was measured within
    ``max_extrapolation_s`` (its offset is only as good as theirs; at the edge of a view a
    stale trunk carried the root the wrong way). Applied with two cameras too it raised
    the scripted tasks' wrist error by 0.5-1.7 cm, so it is limited to one."""
    root_confirm: bool = False
    """With ``root_from_all_joints``: a root placed anew (none for ``root_gate_timeout_s``:
    at start, or when the person comes back into view) counts only once a newer frame
    confirms it within the jump gate's reach."""
    root_torso_votes: int = 0
    """With ``root_from_all_joints``: the root is placed only when at least this many torso
    joints (pelvis, spine, shoulders) vote, over all fresh cameras: a lone wrist or shoulder
    of a person otherwise hidden carries its whole arm's error and its own depth's (at the
    body's edge, the background's); 0 turns it off."""
    links_sure_only: bool = False
    trunk_length_check: bool = False
    """A camera whose trunk (pelvis to shoulder midpoint) is longer or shorter than the
    fused one by more than ``length_gate`` has no usable pelvis, spine, shoulder midpoint
    or hips: its torso lies on an occluder or the background (every joint there read the
    same wrong depth, so each alone looks plausible). Unknown lengths do not count, except
    when the root is placed anew (no root for ``root_gate_timeout_s``): then only a camera
    that sees the whole trunk at its length may place it."""
    shoulder_width_gate: float = 0.0
    """A camera whose shoulders lie farther apart or closer together than the two fused
    clavicles by more than this fraction of them has no usable shoulder midpoint or spine:
    one shoulder read the background, and the midpoint between them is off by half of it
    while the trunk keeps a plausible length; 0 turns it off."""
    max_hip_width_m: float = 0.0
    """A camera whose hips lie farther apart than this has no usable pelvis, spine or hips
    (a hip at the body's edge that read the background is metres off); 0 turns it off."""
    root_step_scale_m: float = 0.0
    """Weight each camera's root votes by 1 / (1 + (depth_step / scale)^2): a camera with an
    occluder on its hip lines (Sec. 2.6) counts less; 0 turns it off."""
    prior_lengths: bool = False
    """Until the link lengths are captured, fuse with an average adult's
    (:data:`~skelfuse.fusion.lengths.PRIOR_LENGTHS_M`), their spread in the joints'
    radii: a person who walks in is placed at once instead of only after the capture."""
    radius_scale: float = 2.8
    """Each joint's radius (the bound on its error that the fuser reports) is this times the
    root of the summed squares of its root's and its links' errors: calibrated by
    ``skelfuse bench radii`` for the improved mode so that every true joint lies within
    its radius in 99.9 % of whole-body frames (``docs/results.md``); the scale of a
    skeleton that moves at ``radius_full_m_s`` or faster, or whose pace is not known."""
    radius_scale_slow: float = 2.8
    """The scale while the fused skeleton's fastest joint has moved no faster than
    ``radius_slow_m_s`` for ``radius_pace_hold_s`` (the error's tail lies in motion;
    ``skelfuse bench radii`` calibrates it on the slow frames); linear in the pace
    between the two speeds."""
    radius_slow_m_s: float = 0.75
    """Up to this pace (m/s, the fused skeleton's fastest joint) ``radius_scale_slow``
    holds."""
    radius_full_m_s: float = 1.0
    """From this pace (m/s) on ``radius_scale`` holds."""
    radius_pace_hold_s: float = 0.5
    """The pace is the peak of the fastest joint's speed over this long (s): a body that
    stops keeps the full scale this long, and one that starts moving gets it at once."""
    radius_single_rad: float = 0.05
    """The least angle (rad) a link measured by one camera may be off by."""
    radius_agreed_rad: float = 0.03
    """The least angle (rad) a link may be off by where two or more cameras' candidates
    pass the gates."""
    radius_root_m: float = 0.10
    """The least error (m) of a measured root (a depth camera sees the body's surface, the
    joint lies behind it); the votes' spread adds to it."""
    radius_view_m: float = 0.14
    """A camera's own error on a torso joint (half a large adult's chest depth: it sees the
    surface): a torso joint's radius reaches this beyond the farthest fresh camera's sure
    view of it."""


PAPER = FusionParams()
IMPROVED = replace(
    PAPER,
    mode="improved",
    length_gate=0.2,
    root_from_all_joints=True,
    outlier_gate_m=0.25,
    use_confidence=True,
    pooled_capture=True,
    root_filter=True,
    root_decay_rate_per_s=1.0,
    root_step_scale_m=0.1,
    root_jump_gate_m=0.10,
    smoother="adaptive",
    adaptive_speed_coeff=10.0,
    adaptive_links_only=True,
    agree_angle_rad=0.5,
    fused_rate_rad_s=20.0,
    lone_torso_rate_rad_s=6.0,
    mirror_gate=True,
    max_extrapolation_s=0.2,
    radius_scale_slow=1.0,
    rates_from_accepted=True,
    root_sure_joints_only=True,
    max_hip_width_m=0.4,
    trunk_length_check=True,
    shoulder_width_gate=0.5,
    links_sure_only=True,
    root_torso_votes=1,
    root_confirm=True,
    root_fresh_chains_only=True,
    root_gate_timeout_s=1.5,
    prior_lengths=True,
)
"""The improved mode: what helped on the benchmark (``docs/fusion.md``, ablation table).
Blending the candidates was tried and left off: it did not help."""


def preset(mode: Mode) -> FusionParams:
    """The parameters of a mode."""
    if mode == "paper":
        return PAPER
    if mode == "improved":
        return IMPROVED
    raise ValueError(f"unknown fusion mode {mode!r}; expected one of {', '.join(MODES)}")
