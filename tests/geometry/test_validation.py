"""End-to-end MuJoCo validation of joint trajectories on the shipped arm (validate_trajectory)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from promplan.errors import InvalidInputError, ModelError
from promplan.geometry.kinematics import frame_poses
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene
from promplan.geometry.validation import CONTROLLERS, ValidationReport, validate_trajectory


@pytest.fixture(scope="module")
def arm() -> object:
    return load_robot("arm7")


def min_jerk(qa: np.ndarray, qb: np.ndarray, n: int = 101) -> np.ndarray:
    """(n, d) minimum-jerk interpolation from qa to qb (zero end velocity/acceleration)."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    return qa + (qb - qa) * (10 * s**3 - 15 * s**4 + 6 * s**5)


QA = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.2, 0.0])
QB = np.array([1.0, -0.3, 0.5, -1.0, 0.5, 0.6, 1.0])


def translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


# ----------------------------------------------------------------------------- success


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_smooth_motion_in_empty_scene_tracks_and_succeeds(arm, controller) -> None:
    Q = min_jerk(QA, QB)
    report = validate_trajectory(arm, None, Q, 2.0, controller=controller)
    assert isinstance(report, ValidationReport)
    assert report.success, report.reasons
    assert report.reasons == ()
    assert report.contacts == () and report.self_contacts == ()
    assert report.violations == ()
    assert report.n_steps == 2000 and report.duration == pytest.approx(2.0)
    assert not report.diverged
    # Computed torque with the exact model: the error is integration error only.
    bound = 1e-3 if controller == "computed_torque" else 0.03
    assert report.tracking.worst < bound
    assert all(r <= m + 1e-15 for r, m in zip(report.tracking.rms, report.tracking.max,
                                              strict=True))
    trace = report.trace
    assert trace is not None
    assert np.allclose(trace.q_ref[0], QA) and np.allclose(trace.q_ref[-1], QB, atol=1e-9)
    assert np.max(np.abs(trace.q - trace.q_ref)) == pytest.approx(report.tracking.worst)


def test_computed_torque_error_shrinks_with_stiffer_gains(arm) -> None:
    """A disturbance-free model: stiffer error dynamics give a smaller tracking error."""
    Q = min_jerk(QA, QB)
    soft = validate_trajectory(arm, None, Q, 2.0, frequency=5.0, keep_trace=False)
    stiff = validate_trajectory(arm, None, Q, 2.0, frequency=60.0, keep_trace=False)
    assert soft.success and stiff.success
    assert stiff.tracking.worst <= soft.tracking.worst + 1e-12


def test_executed_torque_matches_inverse_dynamics(arm) -> None:
    """Computed torque demands M(q) qdd + c(q, qd) of the plan (Pinocchio's rnea)."""
    import pinocchio as pin

    Q = min_jerk(QA, QB)
    report = validate_trajectory(arm, None, Q, 2.0)
    trace = report.trace
    data = pin.Data(arm.model)
    ks = np.arange(0, report.n_steps, 97)
    qdd = np.gradient(trace.qd_ref, trace.t, axis=0)
    for k in ks:
        tau = pin.rnea(arm.model, data, trace.q_ref[k], trace.qd_ref[k], qdd[k])
        assert np.allclose(trace.tau_command[k], tau, atol=0.05, rtol=1e-2)


# ----------------------------------------------------------------------------- contacts


def _sweep() -> np.ndarray:
    qa = np.array([-0.6, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0])
    qb = np.array([0.6, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0])
    return min_jerk(qa, qb)


def test_obstacle_on_the_path_reports_contact_for_the_right_pair(arm) -> None:
    Q = _sweep()
    # A small ball on the middle of link4's axis at mid-motion (Pinocchio kinematics):
    # only link4 can touch it.
    pose = frame_poses(arm, Q[50:51], "link4")[0]
    centre = pose[:3, 3] + 0.1 * pose[:3, 2]
    scene = Scene((Obstacle.sphere("ball", 0.03, translation(centre)),))
    report = validate_trajectory(arm, scene, Q, 2.0)
    assert not report.success
    assert report.contact_pairs == (("link4", "ball"),)
    contact = report.contacts[0]
    assert contact.max_penetration > 0.0 and report.max_penetration == contact.max_penetration
    assert contact.first_time < 1.0 <= contact.last_time + 0.5
    assert contact.n_steps > 0
    assert np.linalg.norm(np.asarray(contact.position) - centre) < 0.03 + 0.05 + 1e-3
    assert any(r.startswith("contact link4 - ball") for r in report.reasons)
    clearance = {(c.link, c.obstacle): c for c in report.clearances}
    assert clearance[("link4", "ball")].min_distance <= -contact.max_penetration + 1e-12
    assert report.min_clearance is not None and report.min_clearance < 0.0


def test_obstacle_beside_the_path_is_a_near_miss(arm) -> None:
    Q = _sweep()
    pose = frame_poses(arm, Q[50:51], "link4")[0]
    # 1 cm beyond link4's surface (radius 0.05), sideways from its axis.
    side = pose[:3, 0]
    centre = pose[:3, 3] + 0.1 * pose[:3, 2] + (0.05 + 0.01 + 0.03) * side
    scene = Scene((Obstacle.sphere("ball", 0.03, translation(centre)),))
    report = validate_trajectory(arm, scene, Q, 2.0, clearance_threshold=0.02)
    assert report.contacts == ()
    assert report.success, report.reasons
    assert ("link4", "ball") in report.near_misses
    c = {(c.link, c.obstacle): c for c in report.clearances}[("link4", "ball")]
    assert 0.0 <= c.min_distance <= 0.0101
    strict = validate_trajectory(arm, scene, Q, 2.0, clearance_threshold=0.02,
                                 require_clearance=True, keep_trace=False)
    assert not strict.success
    assert any("near miss link4 - ball" in r for r in strict.reasons)


def test_self_contact_is_reported(arm) -> None:
    qa = np.array([0.0, 0.5, 0.0, -1.5, 0.0, -1.0, 0.0])
    qb = np.array([0.0, 0.5, 0.0, -2.5, 0.0, -2.0, 0.0])
    report = validate_trajectory(arm, None, min_jerk(qa, qb, 51), 1.5)
    assert not report.success
    assert report.contacts == ()
    assert report.self_contacts, report.reasons
    assert all(c.link < c.other for c in report.self_contacts)
    assert any(r.startswith("self contact") for r in report.reasons)


# ----------------------------------------------------------------------------- limits


def test_planned_position_beyond_a_joint_limit_is_reported(arm) -> None:
    q_max4 = float(arm.q_max[3])  # joint4 upper limit
    qa = QA.copy()
    qb = QA.copy()
    qb[3] = q_max4 + 0.2
    report = validate_trajectory(arm, None, min_jerk(qa, qb), 2.0)
    assert not report.success
    planned = report.violations_of("position", "planned")
    assert [v.joint for v in planned] == ["joint4"]
    v = planned[0]
    assert v.limit == pytest.approx(q_max4)
    # The plan's peak (the spline between waypoints may overshoot it by < 1e-6 rad).
    assert v.excess == pytest.approx(0.2, abs=1e-6)
    assert v.worst_value == pytest.approx(q_max4 + 0.2, abs=1e-6)
    assert v.time > 1.9  # the end of the motion
    # MuJoCo's soft limit lets the executed joint pass its limit a little.
    executed = report.violations_of("position", "executed")
    assert [e.joint for e in executed] == ["joint4"]
    assert 0.0 < executed[0].excess < 0.2


def test_planned_violation_counts_each_time_once(arm) -> None:
    """A waypoint and the spline sample at its time are one planned sample: the count is
    the number of distinct times beyond the limit (waypoints without slack, the spline
    between them with the position tolerance)."""
    from promplan.geometry.validation import resample_reference

    s = np.linspace(0.0, 1.0, 101)
    Q = np.tile(QA, (101, 1))
    Q[:, 3] = -1.0 + 1.4 * np.sin(np.pi * s) ** 2  # joint4 up to 0.4, its limit is 0.3
    t_way = 2.0 * s
    report = validate_trajectory(arm, None, Q, 2.0, keep_trace=False)
    (v,) = report.violations_of("position", "planned")
    ref = resample_reference(t_way, Q, 0.001)
    limit = float(arm.q_max[3])
    times = {round(float(x), 9) for x in ref.t[ref.q[:, 3] > limit + 1e-3]}
    times |= {round(float(x), 9) for x in t_way[Q[:, 3] > limit + 1e-9]}
    waypoints = int(np.sum(Q[:, 3] > limit))
    assert waypoints == 17 and len(times) == 343
    assert v.count == len(times)  # (was 360: 343 samples + the 17 waypoints again)
    # Waypoints off the simulation grid are distinct times of their own.
    t_off = t_way + np.r_[0.0, np.full(99, 3e-4), 0.0]
    off = validate_trajectory(arm, None, Q, t=t_off, keep_trace=False)
    ref = resample_reference(t_off, Q, 0.001)
    expected = int(np.sum(ref.q[:, 3] > limit + 1e-3)) + waypoints
    assert off.violations_of("position", "planned")[0].count == expected


def test_planned_velocity_beyond_its_limit_is_reported(arm) -> None:
    qa = QA.copy()
    qb = QA.copy()
    qb[0] = 2.0
    T = 0.5
    report = validate_trajectory(arm, None, min_jerk(qa, qb), T, keep_trace=False)
    planned = report.violations_of("velocity", "planned")
    assert [v.joint for v in planned] == ["joint1"]
    peak = 15.0 / 8.0 * 2.0 / T  # minimum jerk: max velocity 15/8 * distance / time
    assert planned[0].worst_value == pytest.approx(peak, rel=1e-3)
    assert planned[0].excess == pytest.approx(peak - float(arm.v_max[0]), rel=1e-3)
    assert planned[0].time == pytest.approx(T / 2, abs=2e-3)
    assert [v.joint for v in report.violations_of("velocity", "executed")] == ["joint1"]
    assert not report.success


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_torque_saturation_is_reported(arm, controller) -> None:
    # joint2 needs about 28 N m against gravity on this motion.
    weak = dataclasses.replace(arm, tau_max=np.where(np.arange(7) == 1, 25.0, arm.tau_max))
    report = validate_trajectory(weak, None, min_jerk(QA, QB), 2.0, controller=controller)
    torque = report.violations_of("torque", "executed")
    assert [v.joint for v in torque] == ["joint2"]
    assert abs(torque[0].worst_value) > 25.0 and torque[0].limit in (-25.0, 25.0)
    trace = report.trace
    assert np.max(np.abs(trace.tau_applied[:, 1])) <= 25.0 + 1e-9  # the actuator saturates
    assert np.abs(trace.tau_command[:, 1]).max() == pytest.approx(abs(torque[0].worst_value))
    assert not report.success


def test_unstable_simulation_is_reported_as_diverged(arm) -> None:
    """Gains far beyond what a 1 ms step can integrate blow the simulation up."""
    free = dataclasses.replace(arm, tau_max=np.full(7, np.inf))
    Q = min_jerk(QA, QB, 11)
    report = validate_trajectory(free, None, Q, 0.5, frequency=1e4)
    assert report.diverged and not report.success
    assert report.reasons[0].startswith("simulation diverged")
    trace = report.trace
    assert 0 <= trace.diverged_step < report.n_steps
    assert np.all(np.isnan(trace.q[trace.diverged_step + 1:]))


# ----------------------------------------------------------------------------- determinism


def test_same_inputs_give_identical_reports(arm) -> None:
    Q = _sweep()
    pose = frame_poses(arm, Q[50:51], "link4")[0]
    scene = Scene((Obstacle.sphere("ball", 0.03, translation(pose[:3, 3] + 0.1 * pose[:3, 2])),
                   Obstacle.halfspace("floor")))
    a = validate_trajectory(arm, scene, Q, 2.0)
    b = validate_trajectory(arm, scene, Q, 2.0)
    assert a == b
    assert a.to_dict() == b.to_dict()
    for x, y in zip(a.trace, b.trace, strict=True):
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y, equal_nan=True)
        else:
            assert x == y


def test_report_dict_is_json_safe(arm) -> None:
    scene = Scene((Obstacle.halfspace("floor"),))
    report = validate_trajectory(arm, scene, min_jerk(QA, QB, 11), 1.0, keep_trace=False)
    # The scene may come as its JSON dict (as a service request carries it).
    assert validate_trajectory(arm, scene.to_dict(), min_jerk(QA, QB, 11), 1.0,
                               keep_trace=False) == report
    d = report.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["success"] is report.success
    assert back["tracking"]["max"] == list(report.tracking.max)
    assert back["clearances"][0]["link"] == report.clearances[0].link
    assert "trace" not in back
    assert ValidationReport.from_dict(back) == report
    with pytest.raises(InvalidInputError, match="report"):
        ValidationReport.from_dict({"robot": "arm7"})


def test_failed_report_round_trips_through_json(arm) -> None:
    Q = _sweep()
    pose = frame_poses(arm, Q[50:51], "link4")[0]
    scene = Scene((Obstacle.sphere("ball", 0.03, translation(pose[:3, 3] + 0.1 * pose[:3, 2])),))
    report = validate_trajectory(arm, scene, Q, 2.0, keep_trace=False)
    assert report.contacts and report.reasons and not report.success
    back = ValidationReport.from_dict(json.loads(json.dumps(report.to_dict(),
                                                            allow_nan=False)))
    assert back == report


def test_distances_off_and_capped(arm) -> None:
    scene = Scene((Obstacle.box("box", [0.1, 0.1, 0.1], translation([0.5, 0.3, 0.6])),))
    Q = min_jerk(QA, QB)
    full = validate_trajectory(arm, scene, Q, 2.0, keep_trace=False)
    off = validate_trajectory(arm, scene, Q, 2.0, distances=False, keep_trace=False)
    capped = validate_trajectory(arm, scene, Q, 2.0, distance_cap=0.05, keep_trace=False)
    assert off.clearances == () and off.min_clearance is None
    assert len(full.clearances) == 7  # links 1..7 (link0 is welded to the world)
    for a, b in zip(full.clearances, capped.clearances, strict=True):
        assert (a.link, a.obstacle) == (b.link, b.obstacle)
        assert b.min_distance == pytest.approx(min(a.min_distance, 0.05), abs=1e-12)
    # The rest of the report does not depend on the distances.
    assert dataclasses.replace(full, clearances=(), min_clearance=None) == off


def test_waypoint_times_and_velocities(arm) -> None:
    Q = min_jerk(QA, QB, 21)
    t = np.linspace(0.0, 2.0, 21) ** 1.0 + 3.0  # shifted start: times are relative
    a = validate_trajectory(arm, None, Q, t=t, keep_trace=False)
    b = validate_trajectory(arm, None, Q, t, keep_trace=False)  # positional times
    assert a == b and a.duration == pytest.approx(2.0)
    s = np.linspace(0.0, 1.0, 21)[:, None]
    Qd = (QB - QA) * (30 * s**2 - 60 * s**3 + 30 * s**4) / 2.0
    Qdd = (QB - QA) * (60 * s - 180 * s**2 + 120 * s**3) / 4.0
    c = validate_trajectory(arm, None, Q, 2.0, Qd=Qd, Qdd=Qdd)
    assert c.success, c.reasons
    # The quintic Hermite spline through exact derivatives reproduces the quintic.
    tt = c.trace.t[:, None] / 2.0
    exact = QA + (QB - QA) * (10 * tt**3 - 15 * tt**4 + 6 * tt**5)
    assert np.max(np.abs(c.trace.q_ref - exact)) < 1e-12


# ----------------------------------------------------------------------------- bad input


def test_bad_inputs_raise_clear_errors(arm) -> None:
    Q = min_jerk(QA, QB, 11)
    bad = Q.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InvalidInputError, match="Q") as err:
        validate_trajectory(arm, None, bad, 1.0)
    assert "NaN" in str(err.value)
    with pytest.raises(InvalidInputError, match=r"shape \(N, 7\)"):
        validate_trajectory(arm, None, Q[:, :6], 1.0)
    with pytest.raises(InvalidInputError, match="at least 2 waypoints"):
        validate_trajectory(arm, None, Q[:1], 1.0)
    with pytest.raises(InvalidInputError, match="'computed_torque', 'position'") as err:
        validate_trajectory(arm, None, Q, 1.0, controller="pd")
    assert err.value.argument == "controller" and "'pd'" in str(err.value)
    with pytest.raises(InvalidInputError, match="exactly one of duration"):
        validate_trajectory(arm, None, Q, 1.0, t=np.linspace(0, 1, 11))
    with pytest.raises(InvalidInputError, match="exactly one of duration"):
        validate_trajectory(arm, None, Q)
    with pytest.raises(InvalidInputError, match="strictly increasing"):
        validate_trajectory(arm, None, Q, t=np.r_[np.linspace(0, 1, 10), 0.5])
    with pytest.raises(InvalidInputError, match="duration"):
        validate_trajectory(arm, None, Q, -1.0)
    with pytest.raises(InvalidInputError, match="sim_dt"):
        validate_trajectory(arm, None, Q, 1.0, sim_dt=0.0)
    with pytest.raises(InvalidInputError, match="at least one simulation step"):
        validate_trajectory(arm, None, Q, 0.0004)
    with pytest.raises(InvalidInputError, match="Qdd"):
        validate_trajectory(arm, None, Q, 1.0, Qdd=np.zeros_like(Q))
    with pytest.raises(InvalidInputError, match="Qd"):
        validate_trajectory(arm, None, Q, 1.0, Qd=np.zeros((10, 7)))
    with pytest.raises(InvalidInputError, match="distance_cap"):
        validate_trajectory(arm, None, Q, 1.0, distance_cap=0.0)
    with pytest.raises(InvalidInputError, match="clearance_threshold"):
        validate_trajectory(arm, None, Q, 1.0, distance_cap=0.1, clearance_threshold=0.2)
    with pytest.raises(InvalidInputError, match="robot"):
        validate_trajectory(object(), None, Q, 1.0)
    with pytest.raises(ModelError, match="MJCF"):
        validate_trajectory(dataclasses.replace(arm, mjcf_path=None), None, Q, 1.0)


NUMERIC_OPTIONS = ("sim_dt", "frequency", "damping_ratio", "distance_cap",
                   "clearance_threshold", "tracking_tolerance", "position_tolerance",
                   "velocity_tolerance", "contact_tolerance")


@pytest.mark.parametrize("name", NUMERIC_OPTIONS)
def test_bools_are_no_numbers(arm, name) -> None:
    """True would pass for 1.0 (a 1 s simulation for duration=True): refused, named."""
    Q = min_jerk(QA, QB, 11)
    with pytest.raises(InvalidInputError, match="not a bool") as err:
        validate_trajectory(arm, None, Q, 1.0, **{name: True})
    assert err.value.argument == name


def test_bool_timing_and_arrays_are_refused(arm) -> None:
    from promplan.geometry.validation import (
        build_simulation_model,
        resample_reference,
        simulate_tracking,
        spec_from_robot_and_scene,
        waypoint_times,
    )

    Q = min_jerk(QA, QB, 11)
    for call, argument in (
        (lambda: validate_trajectory(arm, None, Q, True), "duration"),
        (lambda: validate_trajectory(arm, None, Q, np.True_), "duration"),
        (lambda: validate_trajectory(arm, None, Q, t=np.arange(11) > -1), "t"),
        (lambda: validate_trajectory(arm, None, Q > 0, 1.0), "Q"),
        (lambda: validate_trajectory(arm, None, Q, 1.0, Qd=Q > 0), "Qd"),
        (lambda: waypoint_times(11, True), "duration"),
        (lambda: build_simulation_model(arm, None, sim_dt=True), "sim_dt"),
        (lambda: build_simulation_model(arm, None, controller="position",
                                        servo_frequency=True), "servo_frequency"),
        (lambda: build_simulation_model(arm, None, controller="position",
                                        q0=np.ones(7, dtype=bool)), "q0"),
        (lambda: spec_from_robot_and_scene(arm, None, sim_dt=True), "sim_dt"),
        (lambda: resample_reference(np.array([0.0, 1.0]), Q[:2], True), "sim_dt"),
    ):
        with pytest.raises(InvalidInputError, match=r"not a bool|not bools") as err:
            call()
        assert err.value.argument == argument
    sim = build_simulation_model(arm, None)
    ref = resample_reference(np.array([0.0, 0.01]), Q[:2], 0.001)
    for name in ("frequency", "damping_ratio"):
        with pytest.raises(InvalidInputError, match="not a bool"):
            simulate_tracking(sim, ref, **{name: True})
