"""Swept checks between waypoints: subdivide each segment so nothing tunnels.

The robot moves on the straight joint-space segment ``q(s) = q_k + s (q_{k+1} - q_k)``,
s in [0, 1]. Each segment is cut into ``n_k`` equal sub-steps, with either

- ``max_joint_step`` [rad]: ``n_k = ceil(max_j c_j |dq_j| / step)``, where
  ``c_j = max(1, |m|)`` over the URDF mimic joints ``q_m = m q_j + o`` of joint j
  (:func:`joint_step_scale`): a mimic joint moves ``|m| |dq_j|``, and no joint, mimic or
  not, changes by more than ``step`` between checked configurations, or
- ``max_cartesian_step`` [m]: ``n_k = ceil(B_k / step)`` with the motion bound
  ``B_k = max_g sum_j R_k[g, j] |dq_j|`` (:class:`MotionBound`), an upper bound on
  the displacement of ANY point of ANY robot geometry along the segment. The lever arm
  ``R_k[g, j]`` of a revolute joint includes the extension ``max(|q_k,p|, |q_k+1,p|)`` of
  every prismatic joint p between it and geometry g on THIS segment (|q_p| is convex in
  s, so its largest value on the segment is at an end), not the joint limits: an
  unlimited slide, or a waypoint beyond a slide's limit, cannot make it an under-estimate.

With the Cartesian mode, no robot point moves more than ``step`` between two checked
configurations; a robot geometry of radius r crossing a wall of thickness t must move at
least ``t + 2 r`` through it, so a step below ``t + 2 r`` cannot tunnel (self pairs move
relative to each other by at most twice the step).

The third mode, ``contact_tolerance`` [m], is conservative advancement (continuous
collision detection): at s the signed distance d_p of every pair is known and pair p
approaches contact at most at rate ``B_p = sum_j R_k[a, j] |dq_j|`` per unit s (self pairs:
only the joints not shared by both chains, :func:`pair_rate_matrix`), so the segment is
free up to ``s + min_p d_p / B_p``. The check advances by that step (all segments in one
batch per iteration) and reports a contact where some d_p <= ``contact_tolerance``; that
pair then leaves the step computation and the others keep advancing, so the per-pair
flags cover the whole segment. It cannot tunnel through any obstacle, however thin; a
reported contact is a configuration within the tolerance of touching (a near miss
counts). It needs exact distances (coal; python-fcl's GJK error is ~2e-3 m: use a larger
tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from promplan.deadline import Deadline, check_deadline
from promplan.errors import InvalidInputError, ModelError
from promplan.geometry.collision.backend import CollisionBackend
from promplan.geometry.collision.batching import join_arrays, map_chunks
from promplan.geometry.collision.results import SweptReport
from promplan.geometry.collision.shapes import geometry_extent
from promplan.validation import FloatArray, as_array, check_range, freeze

if TYPE_CHECKING:
    from promplan.geometry.robot import Robot

__all__ = [
    "MAX_SWEPT_SAMPLES",
    "MotionBound",
    "SweptResolution",
    "advance_conservatively",
    "check_swept",
    "coupled_columns",
    "interior_configurations",
    "joint_step_scale",
    "motion_bound_matrix",
    "motion_bounds",
    "pair_rate_matrix",
    "segment_levers",
    "segment_samples",
]

MAX_SWEPT_SAMPLES = 2_000_000
"""Refuse more interior configurations than this in one swept check (raise the step)."""

_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")


@dataclass(frozen=True)
class SweptResolution:
    """How segments are checked: exactly one of the three settings.

    Attributes
    ----------
    max_joint_step : float | None
        Largest change of any joint between checked configurations [rad or m] (a URDF
        mimic joint's too: ``|m|`` times its primary's, :func:`joint_step_scale`).
    max_cartesian_step : float | None
        Largest motion of any robot point between checked configurations [m].
    contact_tolerance : float | None
        Conservative advancement: distance [m] at or below which a contact is reported.
    """

    max_joint_step: float | None = None
    max_cartesian_step: float | None = None
    contact_tolerance: float | None = None

    def __post_init__(self) -> None:
        given = [v is not None for v in (self.max_joint_step, self.max_cartesian_step,
                                         self.contact_tolerance)]
        if sum(given) != 1:
            raise InvalidInputError("swept_resolution", "exactly one of max_joint_step, "
                                    "max_cartesian_step, contact_tolerance", repr(self))
        if self.contact_tolerance is not None:
            object.__setattr__(self, "contact_tolerance", check_range(
                "swept_resolution.contact_tolerance", self.contact_tolerance, 0.0,
                low_open=True))
        if self.max_joint_step is not None:
            object.__setattr__(self, "max_joint_step", check_range(
                "swept_resolution.max_joint_step", self.max_joint_step, 0.0, low_open=True))
        if self.max_cartesian_step is not None:
            object.__setattr__(self, "max_cartesian_step", check_range(
                "swept_resolution.max_cartesian_step", self.max_cartesian_step, 0.0,
                low_open=True))

    @property
    def mode(self) -> str:
        """``"joint"``, ``"cartesian"`` or ``"conservative"``."""
        if self.max_joint_step is not None:
            return "joint"
        return "cartesian" if self.max_cartesian_step is not None else "conservative"

    @property
    def step(self) -> float:
        """The bound in use (the contact tolerance in the conservative mode)."""
        for v in (self.max_joint_step, self.max_cartesian_step, self.contact_tolerance):
            if v is not None:
                return float(v)
        raise InvalidInputError("swept_resolution", "one setting", "none")  # unreachable

    @classmethod
    def coerce(cls, value: Any) -> SweptResolution:
        """A SweptResolution from itself or a number (a max joint step [rad])."""
        if isinstance(value, SweptResolution):
            return value
        return cls(max_joint_step=check_range("swept_resolution", value, 0.0, low_open=True))


@dataclass(frozen=True)
class MotionBound:
    """Lever arms of every robot geometry, as a function of the prismatic extensions.

    The displacement of any point of geometry g when the joints change by dq, at
    configurations whose prismatic joints satisfy ``|q_p| <= e_p``, is at most
    ``sum_j R[g, j] |dq_j|`` with ``R = lever + sum_p prismatic[:, :, p] e_p``: for a
    revolute joint j upstream of g, the sum of the joint-placement lengths from j down to
    g's joint, plus g's placement offset and extent, plus the extension of every
    prismatic joint in between (triangle inequality); a prismatic joint contributes 1.

    Attributes
    ----------
    lever : (G, n) [m per rad or m per m]
        R with every prismatic joint at q = 0.
    prismatic : (G, n, n)
        ``[g, j, p] = 1`` where prismatic joint p lies between revolute joint j and g.
    names : tuple of str
        Joint name per velocity index (for messages).
    coupled : (n,) bool | None
        Velocity indices that move several joints (a URDF mimic joint's primary:
        :func:`coupled_columns`), None if none does.
    joint_scale : (n,) | None
        Largest change of any joint per unit change of each configuration index
        (:func:`joint_step_scale`), None if no joint is a mimic (all 1).

    A mimic joint (``q_m = m q_p + o``) counts in its primary's column p with ``|m|`` times
    its own lever arm; as a prismatic joint below a revolute one its extension is at
    most ``|m| e_p + |o|``.
    """

    lever: FloatArray
    prismatic: FloatArray
    names: tuple[str, ...]
    coupled: npt.NDArray[np.bool_] | None = None
    joint_scale: FloatArray | None = None

    def matrix(self, extension: FloatArray) -> FloatArray:
        """``R (..., G, n)`` for prismatic extensions ``extension (..., n)`` [m] (the
        entries of revolute joints are ignored)."""
        out: FloatArray = self.lever + np.einsum("gjp,...p->...gj", self.prismatic,
                                                 np.abs(extension))
        return out

    def for_segments(self, Q: FloatArray) -> FloatArray:
        """``R_k (N-1, G, n)`` of every segment of ``Q (N, n)``: the extension of a
        prismatic joint is its largest ``|q|`` at the segment's two ends."""
        A = np.abs(Q)
        return self.matrix(np.maximum(A[:-1], A[1:]))


def motion_bounds(robot: Robot) -> MotionBound:
    """The :class:`MotionBound` of ``robot`` (configuration free).

    Raises
    ------
    ModelError
        For joints other than 1-DoF revolute or prismatic.
    """
    model = robot.model
    objs = list(robot.collision_model.geometryObjects)
    n = int(model.nv)
    lever = np.zeros((len(objs), n))
    prismatic = np.zeros((len(objs), n, n))
    kinds = [j.shortname() for j in model.joints]
    mimics = {mj.name: mj for mj in getattr(robot, "mimic_joints", ())}
    for jid in range(1, model.njoints):
        if kinds[jid] not in _REVOLUTE + _PRISMATIC and str(model.names[jid]) not in mimics:
            raise ModelError(f"joint {model.names[jid]!r} is a {kinds[jid]}; the Cartesian "
                             "motion bound supports 1-DoF revolute and prismatic joints")
    names = [""] * n
    for g, obj in enumerate(objs):
        arm = float(np.linalg.norm(obj.placement.translation)) + geometry_extent(obj.geometry)
        # prismatic joints between the current joint and g: (column, |m|, |o|) with
        # |q_joint| <= |m| |q_column| + |o| (1, 0 for an independent joint)
        below: list[tuple[int, float, float]] = []
        jid = int(obj.parentJoint)
        while jid > 0:
            iv = int(model.idx_vs[jid])
            mimic = mimics.get(str(model.names[jid]))
            scale = 1.0 if mimic is None else abs(mimic.multiplier)
            names[iv] = str(model.names[jid]) if mimic is None else mimic.primary
            if (kinds[jid] in _REVOLUTE if mimic is None else mimic.kind == "revolute"):
                lever[g, iv] += scale * arm
                for p, coefficient, constant in below:
                    prismatic[g, iv, p] += scale * coefficient
                    lever[g, iv] += scale * constant
            else:
                lever[g, iv] += scale
                below.append((iv, scale, 0.0 if mimic is None else abs(mimic.offset)))
            arm += float(np.linalg.norm(model.jointPlacements[jid].translation))
            jid = int(model.parents[jid])
    coupled = coupled_columns(robot)
    freeze(lever, prismatic)
    return MotionBound(lever, prismatic, tuple(names), coupled, joint_step_scale(robot))


def joint_step_scale(robot: Robot) -> FloatArray | None:
    """(n,) largest change of any joint per unit change of each configuration index:
    ``max(1, |m|)`` over the URDF mimic joints ``q_m = m q_j + o`` of index j (1 for a
    joint no mimic follows), None if the robot has no mimic joint.

    The ``max_joint_step`` subdivision multiplies ``|dq_j|`` by it, so that a mimic joint
    also changes by at most the step between checked configurations.
    """
    mimics = getattr(robot, "mimic_joints", ())
    if not mimics:
        return None
    out = np.ones(int(robot.n_dofs))
    for mj in mimics:
        out[mj.primary_index] = max(out[mj.primary_index], abs(float(mj.multiplier)))
    freeze(out)
    return out


def coupled_columns(robot: Robot) -> npt.NDArray[np.bool_] | None:
    """(n,) True at the velocity indices that move several joints (the primary of a URDF
    mimic joint, :attr:`~promplan.geometry.robot.Robot.mimic_joints`), None if there is
    none: a self pair's geometries can move apart through such a column even when both
    chains contain it (:func:`pair_rate_matrix`)."""
    mimics = getattr(robot, "mimic_joints", ())
    if not mimics:
        return None
    out = np.zeros(int(robot.n_dofs), dtype=bool)
    out[[mj.primary_index for mj in mimics]] = True
    freeze(out)
    return out


def motion_bound_matrix(robot: Robot, Q: Any = None) -> FloatArray:
    """Lever arms ``R (G, n)`` [m per rad or m per m] of every robot geometry
    (:class:`MotionBound`), for configurations ``Q (M, n)`` or the joint limits.

    With ``Q``: the bound holds on every segment between rows of ``Q`` (the extension of
    a prismatic joint is its largest ``|q|`` there). Without: at every configuration
    within the joint limits (the swept checks use the segment's own configurations).

    Raises
    ------
    ModelError
        Joints other than 1-DoF revolute or prismatic; without ``Q``, a prismatic joint
        without a finite limit below a revolute one (its lever arm is unbounded).
    """
    bound = motion_bounds(robot)
    if Q is not None:
        Qa = as_array("Q", np.atleast_2d(as_array("Q", Q)), (None, int(robot.model.nv)))
        out = bound.matrix(np.abs(Qa).max(axis=0, initial=0.0))
    else:
        reach = np.maximum(np.abs(np.asarray(robot.q_min, dtype=float)),
                           np.abs(np.asarray(robot.q_max, dtype=float)))
        used = bound.prismatic.any(axis=(0, 1))
        open_ended = np.flatnonzero(used & ~np.isfinite(reach))
        if open_ended.size:
            raise ModelError(
                f"prismatic joint(s) {[bound.names[i] for i in open_ended]} of robot "
                f"{robot.name!r} have no finite limit, so the lever arm of the revolute "
                "joints above them is unbounded; pass the configurations: "
                "motion_bound_matrix(robot, Q)")
        out = bound.matrix(np.where(used, reach, 0.0))
    freeze(out)
    return out


def segment_levers(bound: MotionBound | FloatArray, Q: FloatArray) -> FloatArray:
    """``R_k (N-1, G, n)`` per segment of ``Q (N, n)``: a :class:`MotionBound` evaluated
    on each segment, or a fixed ``(G, n)`` matrix (from :func:`motion_bound_matrix`,
    valid for these configurations) repeated."""
    if isinstance(bound, MotionBound):
        return bound.for_segments(Q)
    R = np.asarray(bound, dtype=float)
    out: FloatArray = np.broadcast_to(R, (max(Q.shape[0] - 1, 0), *R.shape))
    return out


def segment_samples(Q: FloatArray, resolution: SweptResolution,
                    bound: MotionBound | FloatArray | None) -> npt.NDArray[np.int64]:
    """(N-1,) sub-steps per segment for ``resolution`` (``bound``: :func:`motion_bounds`,
    or a :func:`motion_bound_matrix` valid for ``Q``; in the joint mode a
    :class:`MotionBound` brings the mimic joints' :attr:`MotionBound.joint_scale`)."""
    if resolution.mode == "conservative":
        raise InvalidInputError("swept_resolution", "a joint or Cartesian step for fixed "
                                "subdivision", "the conservative mode")
    dQ = np.abs(np.diff(Q, axis=0))
    if resolution.mode == "joint":
        if isinstance(bound, MotionBound) and bound.joint_scale is not None:
            dQ = dQ * bound.joint_scale
        motion = dQ.max(axis=1) if dQ.size else np.zeros(len(dQ))
    else:
        if bound is None:
            raise InvalidInputError("bound", "motion_bound_matrix(robot) (G, n) for the "
                                    "Cartesian mode", "None")
        R = segment_levers(bound, Q)  # (N-1, G, n)
        motion = np.einsum("kgj,kj->kg", R, dQ).max(axis=1) if R.shape[1] else \
            np.zeros(len(dQ))
    n = np.maximum(1, np.ceil(motion / resolution.step - 1e-12)).astype(np.int64)
    return n


def interior_configurations(
    Q: FloatArray, resolution: SweptResolution, bound: MotionBound | FloatArray | None
) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray, npt.NDArray[np.int64]]:
    """Interior configurations of all segments of ``Q (N, n)``.

    Returns
    -------
    Qs : (M, n) configurations, segment by segment
    segment : (M,) int, the segment k of each
    s : (M,) in (0, 1), its position on the segment
    n_samples : (N-1,) int, sub-steps per segment (``n - 1`` interior configurations)
    """
    n_seg = max(Q.shape[0] - 1, 0)
    if n_seg == 0:
        return np.zeros((0, Q.shape[1])), np.zeros(0, np.int64), np.zeros(0), \
            np.zeros(0, np.int64)
    n = segment_samples(Q, resolution, bound)
    total = int(np.sum(n - 1))
    if total > MAX_SWEPT_SAMPLES:
        raise InvalidInputError(
            "swept_resolution", f"a step giving at most {MAX_SWEPT_SAMPLES} interior "
            "configurations", f"{total} with {resolution}")
    seg = np.repeat(np.arange(n_seg), n - 1)
    start = np.concatenate([[0], np.cumsum(n - 1)[:-1]])
    s = (np.arange(total) - np.repeat(start, n - 1) + 1) / np.repeat(n, n - 1)
    Qs: FloatArray = Q[seg] + s[:, None] * (Q[seg + 1] - Q[seg])
    return Qs, seg, s, n


def check_swept(backend: CollisionBackend, Q: FloatArray, resolution: SweptResolution,
                waypoint_pairs: npt.NDArray[np.bool_],
                bound: MotionBound | FloatArray | None, *,
                deadline: Deadline | None = None) -> SweptReport:
    """Swept check of every segment of ``Q (N, n)``.

    ``waypoint_pairs (N, P)`` are the pair flags at the waypoints (the segment endpoints).
    Fixed subdivision: interior configurations are checked in one batched yes/no call
    (in chunks with a ``deadline`` check before each, when one is given), then per pair
    only where something collides. Conservative mode: see the module text.
    """
    N, P = waypoint_pairs.shape
    n_seg = max(N - 1, 0)
    if resolution.mode == "conservative":
        if bound is None:
            raise InvalidInputError("bound", "motion_bound_matrix(robot)", "None")
        n, first, pair = advance_conservatively(backend, Q, resolution.step, bound,
                                                deadline=deadline)
    else:
        Qs, seg, s, n = interior_configurations(Q, resolution, bound)
        hit = join_arrays(map_chunks(backend.waypoint_collisions, Qs, deadline,
                                     "swept collision check")) if len(Qs) \
            else np.zeros(0, dtype=bool)
        pair = np.zeros((n_seg, P), dtype=bool)
        first = np.full(n_seg, np.nan)
        if np.any(hit):
            idx = np.flatnonzero(hit)
            np.logical_or.at(pair, seg[idx], backend.pair_collisions(Qs[idx]))
            np.fmin.at(first, seg[idx], s[idx])
    if n_seg:
        pair |= waypoint_pairs[:-1] | waypoint_pairs[1:]
        ends = waypoint_pairs[1:].any(axis=1)
        first[ends & np.isnan(first)] = 1.0
        first[waypoint_pairs[:-1].any(axis=1)] = 0.0
    collision = pair.any(axis=1) | ~np.isnan(first)
    freeze(n, collision, first, pair)
    return SweptReport(resolution.mode, resolution.step, n, collision, first, pair)


def pair_rate_matrix(bound: FloatArray, first: npt.NDArray[np.int64],
                     second: npt.NDArray[np.int64], is_self: npt.NDArray[np.bool_],
                     n_robot_geoms: int,
                     coupled: npt.NDArray[np.bool_] | None = None) -> FloatArray:
    """(..., P, n) bound on how fast each pair's distance can shrink per unit joint
    motion, from lever arms ``bound (..., G, n)``.

    Obstacle pair: ``R[a]``. Self pair: joints shared by both chains move the two
    geometries rigidly together (the distance does not change), so only the others count:
    ``R[a] * [j not in chain(b)] + R[b] * [j not in chain(a)]`` (``R > 0`` marks a chain).
    A ``coupled`` column (``(n,)`` bool, :func:`coupled_columns`: it also drives mimic
    joints, possibly on one chain only) counts ``R[a] + R[b]`` (triangle inequality).
    """
    Ra = bound[..., first, :]
    Rb = bound[..., np.where(is_self, second, 0).clip(max=n_robot_geoms - 1), :]
    own = np.where(Rb > 0, 0.0, Ra) + np.where(Ra > 0, 0.0, Rb)
    if coupled is not None:
        own = np.where(coupled, Ra + Rb, own)
    out: FloatArray = np.where(is_self[:, None], own, Ra)
    return out


def advance_conservatively(
    backend: CollisionBackend, Q: FloatArray, tolerance: float,
    bound: MotionBound | FloatArray, *,
    stop_at_first: bool = False, max_iterations: int = 100_000,
    deadline: Deadline | None = None,
) -> tuple[npt.NDArray[np.int64], FloatArray, npt.NDArray[np.bool_]]:
    """Conservative advancement along every segment of ``Q (N, n)`` (interiors only).

    All segments advance together, one batched distance call per iteration. A pair that
    comes within ``tolerance`` is recorded and leaves the step computation, so the others
    keep advancing (per-pair flags over the whole segment) unless ``stop_at_first``.
    ``deadline`` (optional :class:`~promplan.deadline.Deadline`) is checked before every
    batched call (stage ``"conservative advancement step k"``).

    Returns
    -------
    n_steps : (N-1,) distance evaluations per segment
    first_contact : (N-1,) s of the first configuration within ``tolerance``, NaN if none
    pair_contact : (N-1, P) pairs that come within ``tolerance`` on the segment
    """
    pairs = backend.pairs
    G = pairs.n_robot_geoms
    n_seg, P = max(Q.shape[0] - 1, 0), len(pairs)
    steps = np.zeros(n_seg, dtype=np.int64)
    first = np.full(n_seg, np.nan)
    contact = np.zeros((n_seg, P), dtype=bool)
    if n_seg == 0 or P == 0:
        return steps, first, contact
    dQ = np.diff(Q, axis=0)
    coupled = bound.coupled if isinstance(bound, MotionBound) else coupled_columns(
        backend.robot)
    rate = np.einsum("kpj,kj->kp", pair_rate_matrix(
        segment_levers(bound, Q), pairs.first, pairs.second, pairs.is_self, G, coupled),
        np.abs(dQ))  # (S, P) per unit s
    s = np.zeros(n_seg)
    pending = rate > 0  # pairs whose status on the segment is still open
    active = np.flatnonzero(pending.any(axis=1))
    for it in range(1, max_iterations + 1):
        if active.size == 0:
            break
        check_deadline(deadline, f"conservative advancement step {it}")
        d = backend.distances(Q[active] + s[active, None] * dQ[active],
                              witnesses=False).distance
        steps[active] += 1
        close = (d <= tolerance) & pending[active]
        hit = close.any(axis=1)
        new = active[hit & np.isnan(first[active])]
        first[new] = s[new]
        contact[active] |= close
        pending[active] &= ~close
        if stop_at_first:
            pending[active[hit]] = False
        open_rate = np.where(pending[active], rate[active], 0.0)
        with np.errstate(divide="ignore"):
            ds = np.where(open_rate > 0, d / open_rate, np.inf).min(axis=1)
        s[active] += ds
        active = active[(s[active] < 1.0) & pending[active].any(axis=1)]
    else:
        raise InvalidInputError("swept_resolution", f"a contact tolerance reached within "
                                f"{max_iterations} advancement steps",
                                f"contact_tolerance={tolerance}")
    return steps, first, contact
