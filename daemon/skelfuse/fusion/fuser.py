"""The fuser: per-camera skeletons in, one fused skeleton out (Fig. 6, Secs. 2.4-2.6).

A small stateful class with no I/O and no clock: time comes only from the observations,
so a replay gives the same output. Each observation updates its camera's row of the
per-camera state (world joints, link quaternions and lengths, the rate gates from that
camera's own successive frames, the length capture); the filters then run on a fixed
tick grid up to the observation's time, each tick choosing per link the candidate
closest to the previous fused quaternion, filtering and placing the chain.

Per-camera state lives in arrays with one row per camera (``_cam_*``), so a tick picks
the fresh cameras with one index instead of stacking per-camera objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.fusion import kinematics
from skelfuse.fusion.filters import AdaptiveSmoother, AlphaBetaGammaFilter, StreamingButterworth
from skelfuse.fusion.lengths import (
    PRIOR_LENGTHS_M,
    PRIOR_SPREAD_M,
    LengthCapture,
    pooled_nominal,
)
from skelfuse.fusion.pace import PaceMeter, scale_at
from skelfuse.fusion.params import FusionParams
from skelfuse.geometry import quaternion
from skelfuse.observation import FusedFrame, Observation
from skelfuse.skeleton import (
    LINK_DISTAL,
    LINK_PROXIMAL,
    N_JOINTS,
    N_LINKS,
    Joint,
    Link,
    derive_confidence,
    derive_joints,
    sure_as_sources,
)

F64 = NDArray[np.float64]
BOOL = NDArray[np.bool_]
I64 = NDArray[np.intp]

EXTRAPOLATED = "extrapolated"
ROOT_FROM_JOINTS = "joints"
_CHAIN_JOINTS = np.array([j for j in Joint if j not in (Joint.LEFT_HIP, Joint.RIGHT_HIP)])
_HIPS = [Joint.LEFT_HIP, Joint.RIGHT_HIP]
_LINKS = np.arange(N_LINKS)
_ON_PATH = kinematics.ON_PATH[_CHAIN_JOINTS]
_VIEW_BOUNDED = np.isin(
    np.arange(N_JOINTS),
    [
        Joint.PELVIS,
        Joint.SPINE,
        Joint.SHOULDER_MID,
        Joint.LEFT_SHOULDER,
        Joint.RIGHT_SHOULDER,
        *_HIPS,
    ],
)
"""The joints whose radius reaches at least to every fresh camera's sure view of them (the
torso: a view of an arm is too often another person's or the occluder's)."""
_TORSO = np.isin(
    _CHAIN_JOINTS,
    [Joint.PELVIS, Joint.SPINE, Joint.SHOULDER_MID, Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER],
)
_TRUNK = [Link.SPINE, Link.NECK]
_TRUNK_JOINTS = np.isin(
    np.arange(N_JOINTS), [Joint.PELVIS, Joint.SPINE, Joint.SHOULDER_MID, *_HIPS]
)
_FROM_HIPS = np.isin(np.arange(N_JOINTS), [Joint.PELVIS, Joint.SPINE, *_HIPS])
"""The joints a camera's hips place: themselves, the pelvis between them, the spine."""
_FROM_SHOULDERS = np.isin(np.arange(N_JOINTS), [Joint.SHOULDER_MID, Joint.SPINE])
"""The joints derived from a camera's two shoulders: their midpoint and the spine."""
_CLAVICLES = [Link.LEFT_CLAVICLE, Link.RIGHT_CLAVICLE]
_MIRROR = np.array(
    [
        Link.SPINE,
        Link.NECK,
        Link.RIGHT_CLAVICLE,
        Link.LEFT_CLAVICLE,
        Link.RIGHT_UPPER_ARM,
        Link.RIGHT_FOREARM,
        Link.LEFT_UPPER_ARM,
        Link.LEFT_FOREARM,
    ]
)
"""Each link's left/right mirror (the trunk's links are their own)."""
_NO_JOINTS = np.full((N_JOINTS, 3), np.nan)
_NO_LINKS = np.full((N_LINKS, 4), np.nan)
_NO_LENGTHS = np.full(N_LINKS, np.nan)
_NO_ERR = np.zeros(N_JOINTS)
for _a in (_NO_JOINTS, _NO_LINKS, _NO_LENGTHS, _NO_ERR):
    _a.setflags(write=False)


@dataclass(frozen=True, slots=True)
class CameraModel:
    """A camera of the cell as the fusion sees it."""

    name: str
    """Name used in observations and outputs."""
    to_world: F64
    """``(4, 4)`` camera frame -> world frame (metres, world z up)."""


Filter = AlphaBetaGammaFilter | AdaptiveSmoother


class Fuser:
    """Fuses observations of any number of cameras; one call per observation."""

    def __init__(self, cameras: Sequence[CameraModel], params: FusionParams) -> None:
        if not cameras:
            raise ValueError("the fuser needs at least one camera")
        names = [c.name for c in cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        self.params = params
        self.dt = 1.0 / params.tick_hz
        self.names = names
        self._index = {n: i for i, n in enumerate(names)}
        fixed = np.full(N_JOINTS, params.radius_root_m)
        fixed[_HIPS] *= 2.0
        self._fixed_err = fixed
        """The joints' fixed error bounds once captured (the root's least error; a hip's
        offset as much again)."""
        self._fixed_err_prior = fixed + kinematics.PATH_SUM @ PRIOR_SPREAD_M
        """The same while the prior stands in: its length bounds along each chain too."""
        self._R = np.array([c.to_world[:3, :3] for c in cameras])
        self._p = np.array([c.to_world[:3, 3] for c in cameras])
        self._captures = [LengthCapture(params.lengths) for _ in cameras]
        n = len(cameras)
        self._cam_t = np.full(n, -math.inf)
        """``(C,)`` capture time of each camera's newest frame."""
        self._cam_joints = np.full((n, N_JOINTS, 3), np.nan)
        """``(C, J, 3)`` world-frame joints of the newest frame, derived joints filled."""
        self._cam_q = np.full((n, N_LINKS, 4), np.nan)
        self._cam_theta = np.full((n, N_LINKS), np.nan)
        self._cam_lengths = np.full((n, N_LINKS), np.nan)
        self._cam_rates_ok = np.zeros((n, N_LINKS), dtype=bool)
        """``(C, L)`` the rate gates of Fig. 6, from each camera's own successive frames."""
        self._cam_accepted_t = np.full((n, N_LINKS), -math.inf)
        self._cam_accepted_q = np.full((n, N_LINKS, 4), np.nan)
        self._cam_accepted_theta = np.full((n, N_LINKS), np.nan)
        """``(C, L)``: each camera's link as of its last frame that passed the rate gates
        (``rates_from_accepted``)."""
        self._cam_step = np.full(n, math.inf)
        """``(C,)`` Sec. 2.6 depth-step score (inf = unknown)."""
        self._cam_conf = np.ones((n, N_JOINTS))
        self._cam_sure = np.ones((n, N_JOINTS), dtype=bool)
        """``(C, J)`` the joints each camera's newest frame is sure of (:func:`sure_joints`)."""
        self._next_tick: float | None = None
        self._pace = PaceMeter(params.radius_pace_hold_s)
        """The fused skeleton's pace, for the radius scale (:func:`scale_at`)."""
        self.reset()

    def reset(self) -> None:
        """Forget the person: lengths, filters and the fused state (cameras keep their frames)."""
        p = self.params
        for cap in self._captures:
            cap.reset()
        self.lengths: F64 | None = None
        self._butter = StreamingButterworth(
            4 * N_LINKS, p.butterworth_order, p.butterworth_cutoff_ratio
        )
        adaptive = p.smoother == "adaptive"
        self._link_filter = self._filter(
            4 * N_LINKS,
            4,
            p.adaptive_speed_coeff,
            p.adaptive_speed_floor,
            adaptive and not p.adaptive_root_only,
            p.decay_rate_per_s,
        )
        self._root_filter = self._filter(
            3,
            3,
            p.adaptive_root_speed_coeff,
            p.adaptive_root_speed_floor,
            adaptive and not p.adaptive_links_only,
            p.root_decay_rate_per_s,
        )
        self._q: F64 | None = None
        self._pace.reset()
        self._root: F64 | None = None
        self._root_measured_t = -math.inf
        self._root_measured: F64 = np.zeros(3)
        self._root_candidate: tuple[float, float, F64] | None = None
        """(tick, newest frame, root) of a root placed anew and not yet confirmed."""
        self._joints: F64 = np.full((N_JOINTS, 3), np.nan)
        self._sources: tuple[str, ...] = (EXTRAPOLATED,) * N_LINKS
        self._link_measured_t = np.full(N_LINKS, -math.inf)
        """``(L,)`` time of each fused link's last measurement."""
        self._root_source = EXTRAPOLATED
        self._stale_links: BOOL | None = None
        """``(L,)`` links extrapolated longer than ``max_extrapolation_s`` (improved 11)."""
        self._valid = False
        self._last_seen = -math.inf
        # What the fuser knows of its own error (issue "availability"): per link the error
        # of its tip relative to its base at its last measurement (m) and that measurement's
        # capture time; the same for the root; per joint their sums along its chain.
        self._link_err = np.zeros(N_LINKS)
        self._link_data_t = np.full(N_LINKS, -math.inf)
        self._root_err = 0.0
        self._root_data_t = -math.inf
        self._joint_err: F64 | None = None
        self._joint_t: F64 | None = None
        self._spread: F64 = np.zeros(N_LINKS)
        """``(L,)`` the captured lengths' spread (0 while the prior stands in: its bounds
        are added apart)."""
        self._chain_err: F64 = _NO_ERR
        self._prior_err: F64 = _NO_ERR
        self._view_err: F64 = _NO_ERR
        self._scale = self.params.radius_scale

    def error_parts(self) -> tuple[F64, F64, F64, float]:
        """The last valid tick's ``(J,)`` parts of the joints' error bounds (m): the chain's
        errors before the scale, the prior's length bounds (0 once captured), and the
        cameras' views' reach (0: none); and the scale it used at the skeleton's pace. The
        bound is the larger of the scale x the first plus the second, and the third
        (``bench radii`` calibrates the scales)."""
        return self._chain_err, self._prior_err, self._view_err, self._scale

    def _lengths_now(self) -> F64 | None:
        """The fused lengths, or the prior's until they are captured (None: neither)."""
        if self.lengths is not None:
            return self.lengths
        return PRIOR_LENGTHS_M if self.params.prior_lengths else None

    def _captured_spread(self) -> F64:
        """``(L,)`` the captured lengths' spread (m): the mean of the cameras' captures'
        (the prior's spread where none is known)."""
        spreads = [c.spread for c in self._captures if c.spread is not None]
        out: F64 = np.mean(spreads, axis=0) if spreads else PRIOR_SPREAD_M
        return out

    def _filter(
        self,
        channels: int,
        group: int,
        speed_coeff: float,
        speed_floor: float,
        adaptive: bool,
        decay_rate_per_s: float,
    ) -> Filter:
        """The speed-adaptive smoother (groups of ``group`` channels), or Sec. 2.5's
        alpha-beta-gamma filter."""
        p = self.params
        if adaptive:
            return AdaptiveSmoother(
                channels,
                group,
                self.dt,
                p.adaptive_min_cutoff_hz,
                speed_coeff,
                derivative_cutoff_hz=p.adaptive_derivative_cutoff_hz,
                decay_rate_per_s=decay_rate_per_s,
                speed_floor=speed_floor,
            )
        return AlphaBetaGammaFilter(channels, self.dt, p.alpha, p.beta, p.gamma, decay_rate_per_s)

    def camera_views(self, since: float, sure: bool = False) -> dict[str, F64]:
        """Each camera's newest world-frame joints ``(J, 3)``, for cameras with a frame
        captured at or after ``since`` (the safety checks compare the views); ``sure``: only
        the joints the camera is sure of (:func:`sure_joints`, a derived one only where it
        is sure of both its sources; NaN elsewhere), what a view may place a person by."""
        out = {}
        for i, n in enumerate(self.names):
            if self._cam_t[i] >= since:
                view = self._cam_joints[i]
                out[n] = np.where(self._cam_sure[i][:, None], view, np.nan) if sure else view
        return out

    # --- input -------------------------------------------------------------------------
    def push(
        self,
        obs: Observation,
        world: F64 | None = None,
        confidence: F64 | None = None,
        sure: BOOL | None = None,
    ) -> FusedFrame:
        """Consume one observation; returns the fused skeleton as of its time. ``world``:
        its joints already carried into the world frame, derived joints filled,
        ``confidence`` its derived confidences and ``sure`` the joints it is sure of
        (:func:`sure_joints` with ``given``; the people form has all three from the
        association; None: computed here)."""
        i = self._index.get(obs.camera)
        if i is None:
            raise ValueError(f"unknown camera {obs.camera!r}; known: {', '.join(self.names)}")
        if obs.t < self._cam_t[i]:
            raise ValueError(
                f"camera {obs.camera!r} went back in time: {obs.t} after {self._cam_t[i]}"
            )
        if self._started() and obs.t - self._last_seen > self.params.lost_timeout_s:
            self.reset()  # the person was gone too long: whoever comes next is measured anew
        self._update_camera(i, obs, world, confidence, sure)
        self._advance(obs.t)
        lengths = self._lengths_now()
        return FusedFrame(
            t=obs.t,
            valid=self._valid,
            joints=self._joints,
            q=self._q if self._q is not None else np.full((N_LINKS, 4), np.nan),
            lengths=lengths if lengths is not None else np.full(N_LINKS, np.nan),
            sources=self._sources,
            root_source=self._root_source,
            root_t=self._root_measured_t,
            stale_links=self._stale_links,
            joint_err=self._joint_err,
            joint_t=self._joint_t,
            speed_m_s=self._pace.speed_m_s,
        )

    def _rates_ok(self, q: F64, theta: F64, q0: F64, theta0: F64, dt: F64 | float) -> BOOL:
        """``(L,)``: the rate gates of Fig. 6 (Sec. 2.4) from a camera's link ``q0`` /
        ``theta0`` to ``q`` / ``theta`` ``dt`` seconds later (NaN compares False)."""
        p = self.params
        if p.axis_gate == "vector_part":
            axis_step = quaternion.norm(q[:, 1:] - q0[:, 1:])
        else:
            axis_step = quaternion.norm(quaternion.axis(q) - quaternion.axis(q0))
        out: BOOL = (np.abs(theta - theta0) < p.max_angle_rate_rad_s * dt) & (
            axis_step < p.max_axis_rate_per_s * dt
        )
        return out

    def _started(self) -> bool:
        """Someone is being fused (lengths captured, or a skeleton on the prior's)."""
        return self.lengths is not None or self._q is not None

    def _update_camera(
        self,
        i: int,
        obs: Observation,
        world: F64 | None = None,
        conf: F64 | None = None,
        sure: BOOL | None = None,
    ) -> None:
        p = self.params
        if np.isfinite(obs.joints).any():
            if world is None:
                world = derive_joints(obs.joints @ self._R[i].T + self._p[i], copy=False)
            q, lengths = kinematics.inverse(world)
            theta = quaternion.angle_from_reference(q)
        else:  # nobody in this frame (what every step below gives for it, without the work)
            world, q = _NO_JOINTS, _NO_LINKS
            lengths = theta = _NO_LENGTHS
        finite = np.isfinite(lengths)
        dt = obs.t - self._cam_t[i]
        if not finite.any():
            self._cam_rates_ok[i] = False
        elif 0.0 < dt <= 4.0 * p.staleness_s:
            # Gates from this camera's own successive frames (Sec. 2.4); NaN compares False.
            ok = self._rates_ok(q, theta, self._cam_q[i], self._cam_theta[i], dt)
            if p.rates_from_accepted and not ok.all():  # where the previous frame passed,
                since = obs.t - self._cam_accepted_t[i]  # it is the last accepted one
                recent = (since > 0.0) & (since <= 4.0 * p.staleness_s)
                from_accepted = self._rates_ok(
                    q, theta, self._cam_accepted_q[i], self._cam_accepted_theta[i], since
                )
                ok |= recent & from_accepted
            self._cam_rates_ok[i] = ok
        else:
            self._cam_rates_ok[i] = finite
        if p.rates_from_accepted:
            passed = self._cam_rates_ok[i]
            self._cam_accepted_t[i, passed] = obs.t
            self._cam_accepted_q[i, passed] = q[passed]
            self._cam_accepted_theta[i, passed] = theta[passed]
        self._cam_t[i] = obs.t
        self._cam_joints[i], self._cam_q[i] = world, q
        self._cam_lengths[i], self._cam_theta[i] = lengths, theta
        self._cam_step[i] = math.inf if obs.depth_step is None else obs.depth_step
        if obs.confidence is not None and p.use_confidence:
            if conf is None:
                conf = derive_confidence(obs.confidence)
            self._cam_conf[i] = np.where(np.isfinite(conf), conf, 1.0)
            if sure is None:
                sure = sure_joints(conf, p, given_joints(obs.joints))
            self._cam_sure[i] = sure
        else:
            self._cam_sure[i] = True
        if not finite.any():
            return  # nothing measured: every capture window is as it was, and so its checks
        self._last_seen = max(self._last_seen, obs.t)
        capture = self._captures[i]
        if capture.nominal is not None:
            return
        if p.use_confidence and p.min_confidence > 0.0:
            sure = self._cam_conf[i] >= p.min_confidence
            lengths = np.where(sure[LINK_PROXIMAL] & sure[LINK_DISTAL], lengths, np.nan)
        if capture.push(lengths):
            captured = [c.nominal for c in self._captures if c.nominal is not None]
            self.lengths = np.mean(captured, axis=0)  # fused lengths: mean over cameras
            self._spread = self._captured_spread()
        elif self.lengths is None and p.pooled_capture:
            pooled = pooled_nominal(self._captures)
            if pooled is not None:
                self.lengths, self._spread = pooled

    # --- ticks -------------------------------------------------------------------------
    def _advance(self, t: float) -> None:
        if self._next_tick is None:
            self._next_tick = t
        pending = math.floor((t - self._next_tick) / self.dt + 1e-9) + 1
        max_pending = max(1, int(self.params.lost_timeout_s * self.params.tick_hz))
        if pending > max_pending:  # a long gap: nothing fresh happened in most of it
            self._next_tick += (pending - max_pending) * self.dt
            pending = max_pending
        for _ in range(max(0, pending)):
            self._tick(self._next_tick)
            self._next_tick += self.dt

    def _tick(self, t: float) -> None:
        p = self.params
        if self._started() and t - self._last_seen > p.lost_timeout_s:
            self.reset()
        age = t - self._cam_t
        # A tick runs when a frame arrives, so the frame that triggered it (captured up to
        # one tick period after the tick's time) is current data too; without it a single
        # camera slower than the tick rate never has a fresh frame at any tick.
        fresh = np.flatnonzero((age >= -self.dt - 1e-9) & (age < p.staleness_s))
        lf = self._lengths_now()
        if lf is None or fresh.size == 0:
            self._valid = False
            return
        trunk_off = self._trunk_off(fresh, lf) if p.trunk_length_check else None
        joint_ok = self._joint_gate(fresh, trunk_off)
        alone = int(joint_ok.any(axis=1).sum()) < 2  # one camera sees the person (12)
        q = self._cam_q[fresh]  # (C, L, 4)
        length_err = np.abs(self._cam_lengths[fresh] - lf)
        gate = p.length_gate * lf
        if self.lengths is None:  # the prior stands in: as far off as the prior may be
            gate = gate + PRIOR_SPREAD_M
        ok = self._cam_rates_ok[fresh] & (length_err < gate)  # Fig. 6 gates
        agreed = np.zeros_like(ok)  # two cameras alike on a link (docs/fusion.md, improved 9)
        if p.agree_angle_rad > 0.0 and fresh.size > 1:
            agreed = _agreeing(q, p.agree_angle_rad) & (length_err < p.length_gate_agreed * lf)
            ok |= agreed
        if self._q is not None and p.fused_rate_rad_s > 0.0:  # a lone camera cannot yank (10)
            rate = np.full(N_LINKS, p.fused_rate_rad_s)
            if p.lone_torso_rate_rad_s > 0.0 and alone:
                rate[_TRUNK] = p.lone_torso_rate_rad_s  # one camera's trunk at its view's edge
            reach = np.minimum(rate * (t - self._link_measured_t), math.pi)
            cos_half = np.abs(np.einsum("cld,ld->cl", q, self._q))
            near = cos_half > np.cos(0.5 * reach)
            ok &= agreed | near
            if p.mirror_gate:  # two cameras that swapped left and right agree on a mirror
                mirrored = np.abs(np.einsum("cld,ld->cl", q, self._q[_MIRROR])) > cos_half
                ok &= near | ~(mirrored & mirrored[:, _MIRROR])  # both sides swapped
        ok &= joint_ok[:, LINK_PROXIMAL] & joint_ok[:, LINK_DISTAL]
        prev = self._q if self._q is not None else self._first_reference(fresh, q, ok)
        if prev is None:
            self._valid = False
            return
        if p.newest_window_s > 0.0:
            t_cam = self._cam_t[fresh][:, None]  # (C, 1)
            newest = np.where(ok, t_cam, -np.inf).max(axis=0)  # (L,)
            ok &= t_cam >= newest - p.newest_window_s
        # Fig. 6: candidate closest to the previous fused quaternion, q ~ -q.
        d_plus = np.abs(q - prev).sum(axis=-1)
        d_minus = np.abs(q + prev).sum(axis=-1)
        q_aligned = np.where((d_minus < d_plus)[..., None], -q, q)
        dist = np.where(ok, np.minimum(d_plus, d_minus), np.inf)
        best = np.argmin(dist, axis=0)  # (L,)
        measured = np.isfinite(dist[best, _LINKS])
        self._link_measured_t[measured] = t
        stale = t - self._link_measured_t > p.max_extrapolation_s  # past the limit (11)
        z = q_aligned[best, _LINKS]
        if p.blend_angle_rad > 0.0:
            z = self._blend(q_aligned, ok, z, fresh)
        f = self._link_filter
        pred = f.predicted().reshape(N_LINKS, 4) if f.started else prev
        zf = np.where(measured[:, None], z, pred).reshape(-1)
        if p.smoother == "butterworth_abg" or p.adaptive_prefilter:
            zf = self._butter.step(zf)  # Sec. 2.5: Butterworth, then alpha-beta-gamma
        x = f.step(zf, np.repeat(measured, 4))
        q_fused = quaternion.normalize(x.reshape(N_LINKS, 4))
        self._q = q_fused
        self._link_errors(fresh, ok, q_aligned, z, q_fused, measured, best, lf)
        names = self.names
        self._sources = tuple(
            names[fresh[b]] if m else EXTRAPOLATED
            for b, m in zip(best.tolist(), measured.tolist(), strict=True)
        )
        offsets = kinematics.offsets_from_pelvis(q_fused, lf)
        root, hips_from = self._place_root(t, fresh, joint_ok, offsets, alone, trunk_off, stale)
        if root is None:
            self._valid = False
            return
        if p.max_extrapolation_s > 0.0:
            if self._stale(t):
                self._valid = False  # nothing seen for a while: no skeleton to vouch for (11)
                return
            # A link extrapolated too long only bounds the joints beyond it (FusedFrame.reach).
            self._stale_links = stale
        joints = offsets + root
        if hips_from is not None:
            cam = self._cam_joints[hips_from]
            joints[_HIPS] = root + cam[_HIPS] - cam[Joint.PELVIS]
        self._joints = joints
        self._valid = True
        self._joint_errors(t, fresh, joint_ok, joints)

    def _joint_errors(self, t: float, fresh: I64, joint_ok: BOOL, joints: F64) -> None:
        """Each joint's error bound: its root's and its chain's links' errors combined as
        independent (root of the sum of squares), scaled as calibrated, plus the fixed
        bounds (:attr:`_fixed_err`, or :attr:`_fixed_err_prior` while the prior stands in);
        a torso joint's at least as far as a fresh camera that sees it
        surely puts it (plus a view's own error: a camera may be the one that is right);
        its data as old as the oldest behind it. The scale follows the skeleton's pace
        (:func:`~skelfuse.fusion.pace.scale_at`)."""
        p = self.params
        pace = self._pace.update(t, joints)
        self._scale = scale_at(
            pace, p.radius_scale_slow, p.radius_scale, p.radius_slow_m_s, p.radius_full_m_s
        )
        var = self._root_err**2 + kinematics.PATH_SUM @ (self._link_err**2)
        self._chain_err = np.sqrt(var)
        # bounds, not spreads: added, not scaled
        self._prior_err = self._fixed_err_prior if self.lengths is None else self._fixed_err
        err = self._scale * self._chain_err + self._prior_err
        views = self._cam_joints[fresh]
        seen = joint_ok & _VIEW_BOUNDED
        if p.use_confidence:
            seen &= self._cam_conf[fresh] >= p.min_confidence
        with np.errstate(invalid="ignore"):
            apart = quaternion.norm(views - joints)
        far = np.where(seen, apart, 0.0).max(axis=0, initial=0.0)
        self._view_err = np.where(far > 0.0, far + p.radius_view_m, 0.0)
        self._joint_err = np.maximum(err, self._view_err)
        chain_t = np.where(kinematics.ON_PATH, self._link_data_t, np.inf).min(axis=1)
        self._joint_t = np.minimum(chain_t, self._root_data_t)

    def _link_errors(
        self,
        fresh: I64,
        ok: BOOL,
        q_aligned: F64,
        z: F64,
        q_fused: F64,
        measured: BOOL,
        best: I64,
        lf: F64,
    ) -> None:
        """Each measured link's error (m, its tip relative to its base): how far its tip may
        be off (at least one camera's or agreeing cameras' least angle times its length, or
        the chord to the farthest candidate that passed the gates, or to the filter's
        output: 2 l sin(angle / 2) = 2 l sqrt(1 - cos^2(angle / 2)), no arccos), plus the
        length's own spread."""
        p = self.params
        cos_z = np.where(ok, np.abs(np.einsum("cld,ld->cl", q_aligned, z)), 1.0).min(axis=0)
        cos_lag = np.abs(np.einsum("ld,ld->l", q_fused, z))
        cos_min = np.nan_to_num(np.minimum(cos_z, cos_lag), nan=1.0)
        chord = 2.0 * np.sqrt(np.maximum(1.0 - cos_min * cos_min, 0.0))
        least = np.where(ok.sum(axis=0) >= 2, p.radius_agreed_rad, p.radius_single_rad)
        err = lf * np.maximum(least, chord) + self._spread
        self._link_err = np.where(measured, err, self._link_err)
        self._link_data_t = np.where(measured, self._cam_t[fresh][best], self._link_data_t)

    def _stale(self, t: float) -> bool:
        """The extrapolation limit: the root, or every link, unmeasured for longer than
        ``max_extrapolation_s`` (a root placed now and then from a lone camera's misread
        joints does not keep a skeleton of long-extrapolated links alive, nor one measured
        link a root that nobody placed)."""
        limit = self.params.max_extrapolation_s
        newest_link = float(self._link_measured_t.max())
        return t - self._root_measured_t > limit or t - newest_link > limit

    def _first_reference(self, fresh: I64, q: F64, ok: BOOL) -> F64 | None:
        """Before any fused quaternion exists: start from the camera with the cleanest
        view of the torso (smallest depth step), the first camera with a link filling
        the others' gaps."""
        order = np.argsort(self._cam_step[fresh], kind="stable")
        if not ok.any():
            return None
        ref = np.zeros((N_LINKS, 4))
        ref[:, 0] = 1.0
        filled = np.zeros(N_LINKS, dtype=bool)
        for c in order:
            take = ok[c] & ~filled
            ref[take] = q[c, take]
            filled |= take
        return ref

    def _joint_gate(self, fresh: I64, trunk_off: F64 | None) -> BOOL:
        """``(C, J)``: joints usable per fresh camera (improved: doubtful and outlying ones out)."""
        p = self.params
        cam = self._cam_joints[fresh]
        seen: BOOL = np.isfinite(cam).all(axis=2)
        if p.max_hip_width_m > 0.0:
            wide = quaternion.norm(cam[:, Joint.LEFT_HIP] - cam[:, Joint.RIGHT_HIP])
            seen[wide > p.max_hip_width_m] &= ~_FROM_HIPS
        if trunk_off is not None:
            seen[trunk_off > p.length_gate] &= ~_TRUNK_JOINTS
        if p.shoulder_width_gate > 0.0 and self.lengths is not None:
            width = quaternion.norm(cam[:, Joint.LEFT_SHOULDER] - cam[:, Joint.RIGHT_SHOULDER])
            off = np.abs(width / self.lengths[_CLAVICLES].sum() - 1.0)
            seen[off > p.shoulder_width_gate] &= ~_FROM_SHOULDERS
        if p.links_sure_only and p.use_confidence and seen.any(axis=1).sum() < 2:
            seen = seen & (self._cam_conf[fresh] >= p.min_confidence)
        if fresh.size < 2:
            return seen
        if p.use_confidence and p.min_confidence > 0.0:
            sure = seen & (self._cam_conf[fresh] >= p.min_confidence)
            # A doubtful joint is left out where another camera sees it surely.
            others_sure = sure.sum(axis=0, keepdims=True) - sure > 0
            seen = seen & (sure | ~others_sure)
        if p.outlier_gate_m <= 0.0 or not self._valid:
            return seen
        d = quaternion.norm(cam - self._joints)
        # Hips are not predicted: they follow the pelvis they are derived from.
        d[:, Joint.LEFT_HIP] = d[:, Joint.PELVIS]
        d[:, Joint.RIGHT_HIP] = d[:, Joint.PELVIS]
        near = seen & (d < p.outlier_gate_m)
        # Reject a joint only where another camera agrees with the prediction.
        others_near = near.sum(axis=0, keepdims=True) - near > 0
        out: BOOL = seen & (near | ~others_near)
        return out

    def _trunk_off(self, fresh: I64, lengths: F64) -> F64:
        """``(C,)``: each fresh camera's trunk (pelvis to shoulder midpoint) length error as
        a fraction of the fused one (NaN where the camera does not see the whole trunk)."""
        fused = float(lengths[_TRUNK].sum())
        off: F64 = np.abs(self._cam_lengths[fresh][:, _TRUNK].sum(axis=1) / fused - 1.0)
        return off

    def _blend(self, q_aligned: F64, ok: BOOL, z: F64, fresh: I64) -> F64:
        """Average the candidates within ``blend_angle_rad`` of the chosen one."""
        cos_half = np.abs(np.sum(q_aligned * z, axis=-1))
        # angle < blend  <=>  |q . z| > cos(blend / 2); no arccos needed
        take = ok & (cos_half > math.cos(0.5 * self.params.blend_angle_rad))
        if int(take.sum()) <= N_LINKS:  # nothing to average with
            return z
        conf = self._cam_conf[fresh]
        w = take * conf[:, LINK_PROXIMAL] * conf[:, LINK_DISTAL]
        s = np.einsum("cl,clk->lk", w, np.where(take[..., None], q_aligned, 0.0))
        has = w.sum(axis=0) > 0
        out: F64 = np.where(has[:, None], quaternion.normalize(s), z)
        return out

    def _place_root(
        self,
        t: float,
        fresh: I64,
        joint_ok: BOOL,
        offsets: F64,
        alone: bool,
        trunk_off: F64 | None,
        stale: BOOL,
    ) -> tuple[F64 | None, int | None]:
        """The pelvis position: Sec. 2.6, or (improved) from all well-seen joints.
        ``alone``: one camera sees the person; ``trunk_off``: each camera's trunk length
        error (None: not checked); ``stale``: ``(L,)`` links unmeasured for longer than
        ``max_extrapolation_s``.

        Returns the root and the camera whose hips are shown beside it (None: none).
        """
        p = self.params
        pelvis_ok = joint_ok[:, Joint.PELVIS]
        steps = self._cam_step[fresh]
        hips_from: int | None = None
        vote_err, vote_t = 0.0, -math.inf
        if pelvis_ok.any():
            # Sec. 2.6: the camera with the smallest maximum depth step on its torso lines
            # (unknown scores are inf; np.argmin keeps the first of equals).
            cand = np.flatnonzero(pelvis_ok)
            hips_from = int(fresh[cand[np.argmin(steps[cand])]])
        root: F64 | None = None
        if p.root_from_all_joints:
            votes = self._cam_joints[fresh][:, _CHAIN_JOINTS] - offsets[_CHAIN_JOINTS]  # (C, K, 3)
            ok = joint_ok[:, _CHAIN_JOINTS]
            if p.root_sure_joints_only and p.use_confidence:
                ok = ok & (self._cam_conf[fresh][:, _CHAIN_JOINTS] >= p.min_confidence)
            if p.root_fresh_chains_only and alone:  # a vote is as good as its chain's offsets
                ok = ok & ~(_ON_PATH & stale).any(axis=1)
            if trunk_off is not None and t - self._root_measured_t > p.root_gate_timeout_s:
                # placed anew: only by a camera that sees the whole trunk at its length
                ok = ok & (trunk_off <= p.length_gate)[:, None]
            if p.root_jump_gate_m > 0.0 and self._root_filter.started:
                ok = ok & self._root_jump_gate(t, votes, ok)[:, None]
            if ok.any() and ok[:, _TORSO].sum() >= p.root_torso_votes:
                w = self._cam_conf[fresh][:, _CHAIN_JOINTS]
                if p.root_step_scale_m > 0.0:
                    s = np.where(np.isfinite(steps), steps, p.root_step_scale_m)
                    w = w / (1.0 + (s / p.root_step_scale_m) ** 2)[:, None]
                recent = t - self._root_measured_t < p.root_gate_timeout_s
                start = self._root_measured if recent else None
                root = _robust_mean(votes[ok], w[ok], p.root_vote_radius_m, start)
                vote_err = float(quaternion.norm(votes[ok] - root).mean())
                voters_t = self._cam_t[fresh][ok.any(axis=1)]
                vote_t = float(voters_t.min())
                self._root_source = ROOT_FROM_JOINTS
                if p.root_confirm and not recent:
                    root = self._confirmed(t, root, float(voters_t.max()))
        elif hips_from is not None:
            root = self._cam_joints[hips_from, Joint.PELVIS].copy()
            vote_err, vote_t = 0.0, float(self._cam_t[hips_from])
            self._root_source = self.names[hips_from]
        if root is None:
            self._root_source = EXTRAPOLATED
            if self._root is None:
                return None, None
            root = self._root_filter.predicted() if p.root_filter else self._root
            hips_from = None
        raw = root
        if p.root_filter:
            measured = self._root_source != EXTRAPOLATED
            lapsed = t - self._root_measured_t > p.max_extrapolation_s > 0.0
            if measured and lapsed:  # no skeleton for a while: start afresh, not from drift
                self._root_filter.reset(root)
            root = self._root_filter.step(root, np.full(3, measured)).copy()
        if self._root_source != EXTRAPOLATED:
            self._root_measured_t = t
            self._root_measured = root
            # its error: the least, or the votes' spread, plus the filter's lag behind them
            lag = float(quaternion.norm(root - raw))
            self._root_err = vote_err + lag
            self._root_data_t = vote_t
        self._root = root
        return root, hips_from

    def _confirmed(self, t: float, root: F64, frame_t: float) -> F64 | None:
        """A root placed anew (none for ``root_gate_timeout_s``) counts only once a newer
        frame puts it within the jump gate's reach of the first: one frame shifted by an
        occluder's or the background's depth, consistent in itself, places nobody."""
        p = self.params
        candidate, self._root_candidate = self._root_candidate, (t, frame_t, root)
        if candidate is None or frame_t <= candidate[1]:
            return None
        reach = p.root_jump_gate_m + p.root_max_speed_m_s * (t - candidate[0])
        if quaternion.norm(root - candidate[2]) > reach:
            return None
        self._root_candidate = None
        return root

    def _root_jump_gate(self, t: float, votes: F64, ok: BOOL) -> BOOL:
        """``(C,)``: cameras whose pelvis vote stays near the last root measurement.

        The root cannot jump: a camera whose votes moved farther than ``root_jump_gate_m``
        plus ``root_max_speed_m_s`` x the time since the last measurement (a shifted
        model-3D skeleton, an occluder read as the hips) is left out; after
        ``root_gate_timeout_s`` without a root measurement every camera counts again.
        """
        p = self.params
        since = t - self._root_measured_t
        keep = np.ones(votes.shape[0], dtype=bool)
        if since > p.root_gate_timeout_s:
            return keep
        gate = p.root_jump_gate_m + p.root_max_speed_m_s * since
        counts = ok.sum(axis=1)
        mean = np.where(ok[..., None], votes, 0.0).sum(axis=1) / np.maximum(counts, 1)[:, None]
        far = quaternion.norm(mean - self._root_measured) > gate
        keep[(counts > 0) & far] = False
        return keep


def sure_joints(confidence: F64, params: FusionParams, given: BOOL | None = None) -> BOOL:
    """``(J,)`` the joints a camera is sure of, from its derived confidences
    (:func:`~skelfuse.skeleton.derive_confidence`): at least ``min_confidence`` (an unknown
    one, NaN, is not); every joint without ``use_confidence`` or a minimum. A joint hidden
    behind someone or something is read at the occluder's depth: placing a person by it
    could put them where they are not. ``given``: ``(J,)`` the joints the camera gave (the
    others derived): a derived one then only where it is sure of both its sources
    (:func:`~skelfuse.skeleton.sure_as_sources`), what who is who and where a view places
    someone go by."""
    if not params.use_confidence or params.min_confidence <= 0.0:
        return np.ones(confidence.shape, dtype=bool)
    out: BOOL = confidence >= params.min_confidence
    return out if given is None else sure_as_sources(out, given)


def given_joints(joints: F64) -> BOOL:
    """``(J,)`` the joints of a camera frame's ``(J, 3)`` joints that it gave (NaN: not
    given, to be derived or unseen)."""
    out: BOOL = np.all(np.isfinite(joints), axis=1)
    return out


def view_sure(joints: F64, confidence: F64 | None, params: FusionParams) -> BOOL:
    """``(J,)`` the joints one camera's view of a person (``(J, 3)``, NaN = not given, and
    its raw confidences or None) is sure of: given (derived ones included) and, with
    confidences, :func:`sure_joints` of the derived ones."""
    out: BOOL = np.all(np.isfinite(derive_joints(joints)), axis=1)
    if confidence is not None:
        out &= sure_joints(derive_confidence(confidence), params)
    return out


def _agreeing(q: F64, angle_rad: float) -> BOOL:
    """``(C, L)``: camera c's link l lies within ``angle_rad`` of another camera's newest
    (q ~ -q). The frames compared are up to a frame interval apart; carrying the other
    camera's link to c's capture time by its own rate was tried and measured worse on the
    benchmark (noise in the rate makes noisy candidates agree)."""
    cos_half = np.abs(np.einsum("cld,kld->ckl", q, q))  # (C, C, L); NaN where unseen
    np.einsum("ccl->cl", cos_half)[...] = 0.0  # not with itself
    out: BOOL = (cos_half > math.cos(0.5 * angle_rad)).any(axis=1)
    return out


def _weighted_median(values: F64, weights: F64) -> F64:
    """Per-column weighted median of ``(N, D)`` values with ``(N,)`` non-negative weights."""
    order = np.argsort(values, axis=0)
    v = np.take_along_axis(values, order, axis=0)
    cw = np.cumsum(weights[order], axis=0)
    idx = np.argmax(cw >= 0.5 * cw[-1], axis=0)
    out: F64 = v[idx, np.arange(values.shape[1])]
    return out


def _robust_mean(votes: F64, weights: F64, scale: float, start: F64 | None = None) -> F64:
    """Robust mean of ``(N, 3)`` votes with Cauchy weights of ``scale`` metres (a vote
    ``scale`` away counts half): one reweighted mean from ``start`` (the last root, when
    recent), or two from the weighted median."""
    root = _weighted_median(votes, weights) if start is None else start
    if weights.sum() <= 0.0:
        return root
    for _ in range(2 if start is None else 1):
        d = quaternion.norm(votes - root) / scale
        ww = weights / (1.0 + d * d)
        root = (ww[:, None] * votes).sum(0) / max(float(ww.sum()), 1e-12)
    return root
