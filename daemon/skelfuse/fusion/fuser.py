"""The fuser: per-camera skeletons in, one fused skeleton out (Fig. 6, Secs. 2.4-2.6).

A small stateful class with no I/O and no clock: time comes only from the observations,
so a replay gives the same output. Each observation updates its camera's track (world
joints, link quaternions and lengths, the rate gates from that camera's own successive
frames, the length capture); the filters then run on a fixed tick grid up to the
observation's time, each tick choosing per link the candidate closest to the previous
fused quaternion, filtering (Butterworth, then alpha-beta-gamma) and placing the chain.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.fusion import kinematics
from skelfuse.fusion.filters import AdaptiveSmoother, AlphaBetaGammaFilter, StreamingButterworth
from skelfuse.fusion.lengths import LengthCapture
from skelfuse.fusion.params import FusionParams
from skelfuse.geometry import quaternion
from skelfuse.observation import FusedFrame, Observation
from skelfuse.skeleton import LINK_DISTAL, LINK_PROXIMAL, N_JOINTS, N_LINKS, Joint, derive_joints

F64 = NDArray[np.float64]
BOOL = NDArray[np.bool_]

EXTRAPOLATED = "extrapolated"
ROOT_FROM_JOINTS = "joints"
_CHAIN_JOINTS = np.array([j for j in Joint if j not in (Joint.LEFT_HIP, Joint.RIGHT_HIP)])


@dataclass(frozen=True, slots=True)
class CameraModel:
    """A camera of the cell as the fusion sees it."""

    name: str
    """Name used in observations and outputs."""
    to_world: F64
    """``(4, 4)`` camera frame -> world frame (metres, world z up)."""


class _Track:
    """Everything the fuser keeps about one camera (its newest frame and history)."""

    def __init__(self, camera: CameraModel, fuser_params: FusionParams) -> None:
        self.name = camera.name
        self.R: F64 = camera.to_world[:3, :3].copy()
        self.p: F64 = camera.to_world[:3, 3].copy()
        self.capture = LengthCapture(fuser_params.lengths)
        self.t = -math.inf
        self.joints: F64 = np.full((N_JOINTS, 3), np.nan)
        self.q: F64 = np.full((N_LINKS, 4), np.nan)
        self.theta: F64 = np.full(N_LINKS, np.nan)
        self.lengths: F64 = np.full(N_LINKS, np.nan)
        self.rates_ok: BOOL = np.zeros(N_LINKS, dtype=bool)
        self.depth_step = math.inf
        self.confidence: F64 = np.ones(N_JOINTS)
        self.seen = False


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
        self._tracks = {c.name: _Track(c, params) for c in cameras}
        self._order = list(self._tracks.values())
        self.reset()

    # --- state -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the person: lengths, filters and the fused state (tracks keep their frames)."""
        p = self.params
        for tr in self._order:
            tr.capture.reset()
        self.lengths: F64 | None = None
        self._butter = StreamingButterworth(
            4 * N_LINKS, p.butterworth_order, p.butterworth_cutoff_ratio
        )
        self._abg: AlphaBetaGammaFilter | AdaptiveSmoother
        self._root_abg: AlphaBetaGammaFilter | AdaptiveSmoother
        if p.smoother == "adaptive" and not p.adaptive_root_only:
            self._abg = AdaptiveSmoother(
                4 * N_LINKS, 4, self.dt, p.adaptive_min_cutoff_hz, p.adaptive_speed_coeff,
                decay_rate_per_s=p.decay_rate_per_s, speed_floor=p.adaptive_speed_floor,
            )  # fmt: skip
        else:
            self._abg = AlphaBetaGammaFilter(
                4 * N_LINKS, self.dt, p.alpha, p.beta, p.gamma, p.decay_rate_per_s
            )
        if p.smoother == "adaptive" and not p.adaptive_links_only:
            self._root_abg = AdaptiveSmoother(
                3, 3, self.dt, p.adaptive_min_cutoff_hz, p.adaptive_root_speed_coeff,
                decay_rate_per_s=p.decay_rate_per_s, speed_floor=p.adaptive_root_speed_floor,
            )  # fmt: skip
        else:
            self._root_abg = AlphaBetaGammaFilter(
                3, self.dt, p.alpha, p.beta, p.gamma, p.decay_rate_per_s
            )
        self._q: F64 | None = None
        self._root: F64 | None = None
        self._joints: F64 = np.full((N_JOINTS, 3), np.nan)
        self._sources: tuple[str, ...] = (EXTRAPOLATED,) * N_LINKS
        self._root_source = EXTRAPOLATED
        self._root_measured_t = -math.inf
        self._root_measured: F64 = np.zeros(3)
        self._valid = False
        self._last_seen = -math.inf
        if not hasattr(self, "_next_tick"):
            self._next_tick: float | None = None

    @property
    def captured_cameras(self) -> list[str]:
        """Cameras whose link lengths have been captured."""
        return [tr.name for tr in self._order if tr.capture.nominal is not None]

    def capture_progress(self) -> dict[str, tuple[int, float]]:
        """Per camera: frames in the capture window and its last ratio-std sum."""
        return {tr.name: (tr.capture.frames, tr.capture.last_std_sum) for tr in self._order}

    # --- input -------------------------------------------------------------------------
    def push(self, obs: Observation) -> FusedFrame:
        """Consume one observation; returns the fused skeleton as of its time."""
        tr = self._tracks.get(obs.camera)
        if tr is None:
            raise ValueError(f"unknown camera {obs.camera!r}; known: {', '.join(self._tracks)}")
        if obs.t < tr.t:
            raise ValueError(f"camera {obs.camera!r} went back in time: {obs.t} after {tr.t}")
        if self.lengths is not None and obs.t - self._last_seen > self.params.lost_timeout_s:
            self.reset()  # the person was gone too long: whoever comes next is measured anew
        self._update_track(tr, obs)
        self._advance(obs.t)
        return FusedFrame(
            t=obs.t,
            valid=self._valid,
            joints=self._joints,
            q=self._q if self._q is not None else np.full((N_LINKS, 4), np.nan),
            lengths=self.lengths if self.lengths is not None else np.full(N_LINKS, np.nan),
            sources=self._sources,
            root_source=self._root_source,
        )

    def _update_track(self, tr: _Track, obs: Observation) -> None:
        p = self.params
        world = derive_joints(obs.joints @ tr.R.T + tr.p)
        q, lengths = kinematics.inverse(world)
        theta = quaternion.angle_from_reference(q)
        finite = np.isfinite(lengths)
        dt = obs.t - tr.t
        if 0.0 < dt <= 4.0 * p.staleness_s:
            # Gates from this camera's own successive frames (Sec. 2.4).
            theta_rate = np.abs(theta - tr.theta)
            if p.axis_gate == "vector_part":
                axis_step = quaternion.norm(q[:, 1:] - tr.q[:, 1:])
            else:
                axis_step = quaternion.norm(quaternion.axis(q) - quaternion.axis(tr.q))
            with np.errstate(invalid="ignore"):
                ok = (theta_rate < p.max_angle_rate_rad_s * dt) & (
                    axis_step < p.max_axis_rate_per_s * dt
                )
            tr.rates_ok = ok & finite
        else:
            tr.rates_ok = finite
        tr.t = obs.t
        tr.joints, tr.q, tr.lengths, tr.theta = world, q, lengths, theta
        tr.depth_step = math.inf if obs.depth_step is None else obs.depth_step
        if obs.confidence is not None and p.use_confidence:
            tr.confidence = np.where(np.isfinite(obs.confidence), obs.confidence, 1.0)
        tr.seen = bool(finite.any())
        if tr.seen:
            self._last_seen = max(self._last_seen, obs.t)
        capture_lengths = lengths
        if p.use_confidence and p.min_confidence > 0.0:
            sure = tr.confidence >= p.min_confidence
            capture_lengths = np.where(sure[LINK_PROXIMAL] & sure[LINK_DISTAL], lengths, np.nan)
        if tr.capture.nominal is None and tr.capture.push(capture_lengths):
            captured = [t.capture.nominal for t in self._order if t.capture.nominal is not None]
            self.lengths = np.mean(captured, axis=0)  # fused lengths: mean over cameras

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
        if self.lengths is not None and t - self._last_seen > p.lost_timeout_s:
            self.reset()
            self._next_tick = t
        fresh = [tr for tr in self._order if tr.t <= t + 1e-9 and t - tr.t < p.staleness_s]
        if self.lengths is None or not fresh:
            self._valid = False
            return
        lf = self.lengths
        joint_ok = self._joint_gate(fresh)
        q = np.stack([tr.q for tr in fresh])  # (C, L, 4)
        ok = np.stack([tr.rates_ok for tr in fresh])
        lengths = np.stack([tr.lengths for tr in fresh])
        with np.errstate(invalid="ignore"):
            ok &= np.abs(lengths - lf) < p.length_gate * lf  # Fig. 6 length gate
        ok &= joint_ok[:, LINK_PROXIMAL] & joint_ok[:, LINK_DISTAL]
        prev = self._q
        if prev is None:
            # First tick: start from the camera with the cleanest view of the torso.
            order = np.argsort([tr.depth_step for tr in fresh], kind="stable")
            first = np.where(ok[order].any(axis=1))[0]
            if first.size == 0:
                self._valid = False
                return
            prev = np.where(ok[order[first[0]], :, None], q[order[first[0]]], q[order].mean(0))
            prev = np.nan_to_num(prev, nan=0.0)
            prev[:, 0] = np.where(quaternion.norm(prev) < 1e-9, 1.0, prev[:, 0])
            prev = quaternion.normalize(prev)
        # Fig. 6: candidate closest to the previous fused quaternion, q ~ -q.
        d_plus = np.abs(q - prev).sum(axis=-1)
        d_minus = np.abs(q + prev).sum(axis=-1)
        q_aligned = np.where((d_minus < d_plus)[..., None], -q, q)
        dist = np.where(ok, np.minimum(d_plus, d_minus), np.inf)
        best = np.argmin(dist, axis=0)  # (L,)
        measured = np.isfinite(dist[best, np.arange(N_LINKS)])
        z = q_aligned[best, np.arange(N_LINKS)]
        if p.blend_angle_rad > 0.0:
            z = self._blend(q_aligned, ok, z, fresh)
        pred = self._abg.predicted().reshape(N_LINKS, 4) if self._abg.started else prev
        z = np.where(measured[:, None], z, pred)
        zf = z.reshape(-1)
        if p.smoother == "butterworth_abg" or p.adaptive_prefilter:
            zf = self._butter.step(zf)  # Sec. 2.5: Butterworth, then alpha-beta-gamma
        x = self._abg.step(zf, np.repeat(measured, 4))
        q_fused = quaternion.normalize(x.reshape(N_LINKS, 4))
        self._q = q_fused
        self._sources = tuple(
            fresh[b].name if m else EXTRAPOLATED for b, m in zip(best, measured, strict=True)
        )
        offsets = kinematics.offsets_from_pelvis(q_fused, lf)
        root, tr_root = self._place_root(t, fresh, joint_ok, offsets)
        if root is None:
            self._valid = False
            return
        joints = offsets + root
        if tr_root is not None:
            for hip in (Joint.LEFT_HIP, Joint.RIGHT_HIP):
                joints[hip] = root + tr_root.joints[hip] - tr_root.joints[Joint.PELVIS]
        self._joints = joints
        self._valid = True

    def _joint_gate(self, fresh: list[_Track]) -> BOOL:
        """``(C, J)``: joints usable per fresh camera (improved: outliers to the prediction)."""
        seen = np.stack([np.isfinite(tr.joints).all(axis=1) for tr in fresh])
        p = self.params
        if p.use_confidence and p.min_confidence > 0.0 and len(fresh) > 1:
            sure = seen & (np.stack([tr.confidence for tr in fresh]) >= p.min_confidence)
            # A doubtful joint is left out where another camera sees it surely.
            others_sure = sure.sum(axis=0, keepdims=True) - sure > 0
            seen = seen & (sure | ~others_sure)
        gate = p.outlier_gate_m
        if gate <= 0.0 or not self._valid or len(fresh) < 2:
            return seen
        pred = self._joints
        d = quaternion.norm(np.stack([tr.joints for tr in fresh]) - pred)
        # Hips are not predicted: they follow the pelvis they are derived from.
        d[:, Joint.LEFT_HIP] = d[:, Joint.PELVIS]
        d[:, Joint.RIGHT_HIP] = d[:, Joint.PELVIS]
        with np.errstate(invalid="ignore"):
            near = seen & (d < gate)
        # Reject a joint only where another camera agrees with the prediction.
        others_near = near.sum(axis=0, keepdims=True) - near > 0
        out: BOOL = seen & (near | ~others_near)
        return out

    def _blend(self, q_aligned: F64, ok: BOOL, z: F64, fresh: list[_Track]) -> F64:
        """Average the candidates within ``blend_angle_rad`` of the chosen one."""
        ang = 2.0 * np.arccos(np.clip(np.abs(np.sum(q_aligned * z, axis=-1)), 0.0, 1.0))
        take = ok & (ang < self.params.blend_angle_rad)
        conf = np.stack([tr.confidence for tr in fresh])
        w = take * conf[:, LINK_PROXIMAL] * conf[:, LINK_DISTAL]
        s = np.einsum("cl,clk->lk", w, np.nan_to_num(q_aligned))
        has = w.sum(axis=0) > 0
        out: F64 = np.where(has[:, None], quaternion.normalize(s), z)
        return out

    def _place_root(
        self, t: float, fresh: list[_Track], joint_ok: BOOL, offsets: F64
    ) -> tuple[F64 | None, _Track | None]:
        """The pelvis position: Sec. 2.6, or (improved) from all well-seen joints."""
        p = self.params
        if p.root_jump_gate_m > 0.0 and self._root_abg.started:
            joint_ok = self._root_jump_gate(t, fresh, joint_ok, offsets)
        usable = [i for i, tr in enumerate(fresh) if joint_ok[i, Joint.PELVIS]]
        by_step = sorted(usable, key=lambda i: fresh[i].depth_step)
        tr_root = fresh[by_step[0]] if by_step else None
        root: F64 | None = None
        if p.root_from_all_joints:
            ok = joint_ok[:, _CHAIN_JOINTS]
            if ok.any():
                stack = np.stack([tr.joints[_CHAIN_JOINTS] for tr in fresh])
                e = (stack - offsets[_CHAIN_JOINTS])[ok]  # each seen joint's vote for the pelvis
                w = np.stack([tr.confidence[_CHAIN_JOINTS] for tr in fresh])
                if p.root_step_scale_m > 0.0:
                    steps = np.array([tr.depth_step for tr in fresh])
                    steps = np.where(np.isfinite(steps), steps, p.root_step_scale_m)
                    w = w / (1.0 + (steps / p.root_step_scale_m) ** 2)[:, None]
                w = w[ok]
                # Robust mean of the votes: start at the weighted median, then a few
                # reweighted means with Cauchy weights of scale root_vote_radius_m.
                root = _weighted_median(e, w)
                if w.sum() > 0.0:
                    for _ in range(3):
                        d = quaternion.norm(e - root) / p.root_vote_radius_m
                        ww = w / (1.0 + d * d)
                        root = (ww[:, None] * e).sum(0) / max(float(ww.sum()), 1e-12)
                    self._root_source = ROOT_FROM_JOINTS
                else:
                    root = None
        elif tr_root is not None:
            root = tr_root.joints[Joint.PELVIS].copy()  # smallest maximum depth step
            self._root_source = tr_root.name
        if root is None:
            self._root_source = EXTRAPOLATED
            if self._root is None:
                return None, None
            root = self._root_abg.predicted() if p.root_filter else self._root
            tr_root = None
        if p.root_filter:
            measured = self._root_source != EXTRAPOLATED
            root = self._root_abg.step(root, np.full(3, measured)).copy()
        if self._root_source != EXTRAPOLATED:
            self._root_measured_t = t
            self._root_measured = root
        self._root = root
        return root, tr_root

    def _root_jump_gate(self, t: float, fresh: list[_Track], joint_ok: BOOL, offsets: F64) -> BOOL:
        """Drop cameras whose pelvis votes jump away from the predicted root (a shifted
        model-3D skeleton, an occluder read as the hips); after ``root_gate_timeout_s``
        without a root measurement every camera counts again."""
        p = self.params
        since = t - self._root_measured_t
        if since > p.root_gate_timeout_s:
            return joint_ok
        pred = self._root_measured
        gate = p.root_jump_gate_m + p.root_max_speed_m_s * since
        out = joint_ok.copy()
        for i, tr in enumerate(fresh):
            sel = _CHAIN_JOINTS[joint_ok[i, _CHAIN_JOINTS]]
            if sel.size == 0:
                continue
            vote = np.median(tr.joints[sel] - offsets[sel], axis=0)
            if float(quaternion.norm(vote - pred)) > gate:
                out[i] = False
        return out


def _weighted_median(values: F64, weights: F64) -> F64:
    """Per-column weighted median of ``(N, D)`` values with ``(N,)`` non-negative weights."""
    order = np.argsort(values, axis=0)
    v = np.take_along_axis(values, order, axis=0)
    cw = np.cumsum(weights[order], axis=0)
    half = 0.5 * cw[-1]
    idx = np.argmax(cw >= half, axis=0)
    out: F64 = v[idx, np.arange(values.shape[1])]
    return out
