"""The validation report: what the simulation of a plan showed, as immutable values.

:class:`ValidationReport` gathers the tracking error per joint, the contacts and their
penetration per (link, obstacle) pair and between links, the joint position / velocity
/ torque limit violations (planned and executed), the clearance of every link-obstacle
pair with the near misses under a threshold, and a success flag with the reasons it
failed. Every field is a plain Python value (floats, ints, strings, tuples), so reports
compare with ``==`` (the raw :class:`~promplan.geometry.validation.tracking.SimulationTrace`
rides along but is excluded from comparison), :meth:`ValidationReport.to_dict` is
JSON-safe and :meth:`ValidationReport.from_dict` reads it back.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any

from promplan.errors import InvalidInputError
from promplan.geometry.validation.tracking import SimulationTrace

__all__ = [
    "ContactSummary",
    "LimitViolation",
    "PairClearance",
    "TrackingError",
    "ValidationReport",
]


def _json_float(x: float) -> float | str | None:
    """JSON has no inf/NaN: write them as strings ("inf", "-inf", "nan")."""
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _jsonable(value: Any) -> Any:
    if is_dataclass(value) and not isinstance(value, type):
        return _jsonable(asdict(value))
    if isinstance(value, float):
        return _json_float(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


@dataclass(frozen=True)
class TrackingError:
    """Executed minus planned joint positions over the simulation.

    Attributes
    ----------
    rms : tuple of float, one per joint [rad]
    max : tuple of float, one per joint [rad]
        Largest absolute error.
    time_of_max : tuple of float, one per joint [s]
    """

    rms: tuple[float, ...]
    max: tuple[float, ...]
    time_of_max: tuple[float, ...]

    @property
    def worst(self) -> float:
        """Largest absolute error over all joints [rad]."""
        return max(self.max, default=0.0)


@dataclass(frozen=True)
class LimitViolation:
    """One joint exceeding one limit.

    Attributes
    ----------
    quantity : str
        ``"position"`` [rad], ``"velocity"`` [rad/s] or ``"torque"`` [N m].
    source : str
        ``"planned"`` (the reference, waypoints included) or ``"executed"`` (the
        simulated motion; for torque: what the controller demanded).
    joint : str
    count : int
        Samples beyond the limit (plus tolerance); for the plan, distinct times (a
        waypoint and the spline sample at its time count once, as the waypoint).
    limit : float
        The bound crossed at the worst sample (signed: ``q_min`` or ``q_max``, ``±v_max``).
    worst_value : float
        Value at the worst sample.
    excess : float
        ``|worst_value - limit|`` (> 0).
    time : float
        Time of the worst sample [s].
    """

    quantity: str
    source: str
    joint: str
    count: int
    limit: float
    worst_value: float
    excess: float
    time: float

    def describe(self) -> str:
        """One-line human summary (used as a failure reason)."""
        unit = {"position": "rad", "velocity": "rad/s", "torque": "N m"}[self.quantity]
        return (f"{self.source} {self.quantity} of {self.joint} beyond its limit "
                f"{self.limit:.4g} {unit} by {self.excess:.3g} {unit} at t={self.time:.3f} s "
                f"({self.count} samples)")


@dataclass(frozen=True)
class ContactSummary:
    """Penetrating contacts between one link and one obstacle (or another link).

    Attributes
    ----------
    link : str
        Robot link (MuJoCo body) name.
    other : str
        Obstacle name (scene name) or, for a self contact, the other link.
    n_steps : int
        Simulation samples with at least one penetrating contact of this pair.
    first_time, last_time : float [s]
    max_penetration : float [m]
        Deepest penetration (``-dist`` of MuJoCo's contact), > 0.
    time_of_max : float [s]
    position : tuple of 3 floats [m]
        World position of the deepest contact.
    """

    link: str
    other: str
    n_steps: int
    first_time: float
    last_time: float
    max_penetration: float
    time_of_max: float
    position: tuple[float, float, float]

    def describe(self, kind: str = "contact") -> str:
        """One-line human summary."""
        return (f"{kind} {self.link} - {self.other}: {1e3 * self.max_penetration:.2f} mm "
                f"penetration at t={self.time_of_max:.3f} s ({self.n_steps} samples from "
                f"t={self.first_time:.3f} s)")


@dataclass(frozen=True)
class PairClearance:
    """Smallest signed distance between one link and one obstacle over the motion.

    Attributes
    ----------
    link, obstacle : str
    min_distance : float [m]
        Negative when they penetrated; equal to the distance cap when they never came
        closer than it.
    time : float [s]
        Time of the minimum.
    near_miss : bool
        ``0 <= min_distance < clearance_threshold``.
    """

    link: str
    obstacle: str
    min_distance: float
    time: float
    near_miss: bool


@dataclass(frozen=True)
class ValidationReport:
    """Outcome of simulating one planned joint trajectory in MuJoCo.

    Attributes
    ----------
    robot : str
    controller : str
        ``"computed_torque"`` or ``"position"``.
    sim_dt : float [s]
    duration : float [s]
        Simulated time.
    n_steps : int
        Simulation steps K (K + 1 samples).
    joint_names : tuple of str
    tracking : TrackingError
    contacts : tuple of ContactSummary
        Robot-obstacle contacts that penetrated (deeper than the contact tolerance),
        sorted by link then obstacle.
    self_contacts : tuple of ContactSummary
        Link-link contacts.
    max_penetration : float [m]
        Deepest robot-obstacle or self penetration (0 if none): of MuJoCo's contacts, and
        of the clearance of a pair that penetrated without a MuJoCo contact.
    violations : tuple of LimitViolation
        Position / velocity / torque limit violations (planned and executed).
    clearances : tuple of PairClearance
        One per monitored link-obstacle pair (empty when distances were off).
    min_clearance : float or None [m]
        Smallest ``min_distance`` over the pairs (None: distances off or no obstacle).
    clearance_threshold : float [m]
        Near-miss threshold.
    near_misses : tuple of (link, obstacle)
        Pairs closer than the threshold without penetrating.
    diverged : bool
        MuJoCo reported a bad acceleration (simulation unstable) and stopped.
    notes : tuple of str
        Approximations made and options of the robot's MJCF overridden (non-convex meshes
        simulated as convex hulls; contacts, constraints, actuation or control clamping
        the MJCF disabled and the validation enabled).
    success : bool
        No contact, no penetration by the clearance measure (deeper than the contact
        tolerance), no violation, no divergence, tracking within tolerance (and no near
        miss when clearance was required).
    reasons : tuple of str
        Why ``success`` is False (empty when it is True).
    trace : SimulationTrace or None
        The raw per-step arrays (excluded from ``==`` and from ``to_dict``).
    """

    robot: str
    controller: str
    sim_dt: float
    duration: float
    n_steps: int
    joint_names: tuple[str, ...]
    tracking: TrackingError
    contacts: tuple[ContactSummary, ...]
    self_contacts: tuple[ContactSummary, ...]
    max_penetration: float
    violations: tuple[LimitViolation, ...]
    clearances: tuple[PairClearance, ...]
    min_clearance: float | None
    clearance_threshold: float
    near_misses: tuple[tuple[str, str], ...]
    diverged: bool
    notes: tuple[str, ...]
    success: bool
    reasons: tuple[str, ...]
    trace: SimulationTrace | None = field(default=None, compare=False, repr=False)

    @property
    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        """``(link, obstacle)`` of every robot-obstacle contact."""
        return tuple((c.link, c.other) for c in self.contacts)

    def violations_of(self, quantity: str | None = None,
                      source: str | None = None) -> tuple[LimitViolation, ...]:
        """The violations of one quantity and/or source (None: any)."""
        return tuple(v for v in self.violations
                     if (quantity is None or v.quantity == quantity)
                     and (source is None or v.source == source))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe dict of every field but ``trace`` (inf/NaN as strings)."""
        out: dict[str, Any] = {f.name: _jsonable(getattr(self, f.name))
                               for f in fields(self) if f.name != "trace"}
        out["tracking"]["worst"] = _json_float(self.tracking.worst)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ValidationReport:
        """Rebuild a report from :meth:`to_dict` output (``trace`` is None).

        Raises
        ------
        InvalidInputError
            A missing or malformed field (named).
        """
        try:
            tracking = d["tracking"]
            return cls(
                robot=str(d["robot"]), controller=str(d["controller"]),
                sim_dt=float(d["sim_dt"]), duration=float(d["duration"]),
                n_steps=int(d["n_steps"]), joint_names=tuple(d["joint_names"]),
                tracking=TrackingError(
                    rms=_floats(tracking["rms"]), max=_floats(tracking["max"]),
                    time_of_max=_floats(tracking["time_of_max"])),
                contacts=tuple(_contact(c) for c in d["contacts"]),
                self_contacts=tuple(_contact(c) for c in d["self_contacts"]),
                max_penetration=float(d["max_penetration"]),
                violations=tuple(LimitViolation(
                    quantity=v["quantity"], source=v["source"], joint=v["joint"],
                    count=int(v["count"]), limit=float(v["limit"]),
                    worst_value=float(v["worst_value"]), excess=float(v["excess"]),
                    time=float(v["time"])) for v in d["violations"]),
                clearances=tuple(PairClearance(
                    link=c["link"], obstacle=c["obstacle"],
                    min_distance=float(c["min_distance"]), time=float(c["time"]),
                    near_miss=bool(c["near_miss"])) for c in d["clearances"]),
                min_clearance=None if d["min_clearance"] is None
                else float(d["min_clearance"]),
                clearance_threshold=float(d["clearance_threshold"]),
                near_misses=tuple((str(a), str(b)) for a, b in d["near_misses"]),
                diverged=bool(d["diverged"]), notes=tuple(d["notes"]),
                success=bool(d["success"]), reasons=tuple(d["reasons"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInputError("report", "a dict from ValidationReport.to_dict()",
                                    f"{type(exc).__name__}: {exc}") from exc


def _floats(values: Any) -> tuple[float, ...]:
    """Floats back from JSON (``float("inf")`` reads the strings "inf", "-inf", "nan")."""
    return tuple(float(v) for v in values)


def _contact(c: Mapping[str, Any]) -> ContactSummary:
    x, y, z = (float(v) for v in c["position"])
    return ContactSummary(link=c["link"], other=c["other"], n_steps=int(c["n_steps"]),
                          first_time=float(c["first_time"]), last_time=float(c["last_time"]),
                          max_penetration=float(c["max_penetration"]),
                          time_of_max=float(c["time_of_max"]), position=(x, y, z))
