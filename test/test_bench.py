"""The simulated bench: rig physics, controllers, Table 5.1 scenarios, table classification, calibration.

Every test asserts numbers a wrong plant or wrong scenario logic would miss. Simulations are
shared through module-scoped fixtures and shortened (``with_(start_s=, end_s=)``) where the
property allows; the full Table 5.1 run (24 simulations) is one fixture.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from eha_fdd.bench.params import BenchParams, EhaPlantParams, IntegrationParams, SensorParams
from eha_fdd.bench.plant import N_STATES, Rig
from eha_fdd.bench.scenarios import (FREE_LOAD_N, JAM_LOAD_N, LOAD_RAMP_S, LOAD_START_S, LOCK_TIME_S,
                                     MOTION_START_S, random_scenario, table_case, with_)
from eha_fdd.bench.simulate import SIGNALS, simulate
from eha_fdd.studies.table import CaseResult, calibrate, run_table
from eha_fdd.core.params import DetectorParams

P = BenchParams()
E = P.plant
QUIET = SensorParams(position_resolution_m=0.0, position_noise_m=0.0, speed_noise_rad_per_s=0.0,
                     force_noise_n=0.0, pressure_noise_pa=0.0)

# Table 5.1 of the thesis, as printed: case -> (jammed, reference, amplitude mm, frequency Hz, load N);
# initial condition 50 mm for all.
THESIS_TABLE_5_1 = {
    1: (True, "sine", 0.25, 2.0, 14000.0), 2: (False, "sine", 0.25, 2.0, 4000.0),
    3: (True, "sine", 0.5, 1.0, 14000.0), 4: (False, "sine", 0.5, 1.0, 4000.0),
    5: (True, "sine", 1.0, 0.5, 14000.0), 6: (False, "sine", 1.0, 0.5, 4000.0),
    7: (True, "sawtooth", 0.25, 2.0, 14000.0), 8: (False, "sawtooth", 0.25, 2.0, 4000.0),
    9: (True, "sawtooth", 0.5, 0.5, 14000.0), 10: (False, "sawtooth", 0.5, 0.5, 4000.0),
    11: (True, "sawtooth", 1.0, 0.5, 14000.0), 12: (False, "sawtooth", 1.0, 0.5, 4000.0),
}


def holding_torque(x) -> float:
    """Motor torque that holds state ``x``: D_p (pa - pb) + b'_M w (Eq. 3.56 at dw = 0)."""
    return E.pump_displacement_m3_per_rad * (x[2] - x[3]) + E.motor_friction_n_m_s_per_rad * x[4]


def motion(sig):
    return sig["t"] >= MOTION_START_S


# ----------------------------------------------------------------------------- shared runs
@pytest.fixture(scope="module")
def jam5():
    """Case 5 (1 mm, 0.5 Hz sine, 14 kN, locked at 19.7 s), full 13 s."""
    return simulate(table_case(5))


@pytest.fixture(scope="module")
def free6():
    """Case 6 (1 mm, 0.5 Hz sine, 4 kN, free), full 13 s."""
    return simulate(table_case(6))


@pytest.fixture(scope="module")
def jam1():
    """Case 1 (0.25 mm 2 Hz sine, 14 kN, locked at 19.7 s), 18.5 s .. 23 s."""
    return simulate(with_(table_case(1), start_s=18.5, end_s=23.0))


# ----------------------------------------------------------------------------- equilibrium
@pytest.mark.parametrize("load", [0.0, 4000.0, 14000.0, -4000.0])
def test_equilibrium_is_a_rest_point_carrying_the_load(load):
    rig = Rig(P)
    x = rig.equilibrium(0.05, load)
    assert len(x) == N_STATES
    assert x[0] == 0.05 and x[1] == 0.0 and x[6] == 0.0 and x[9] == 0.0
    # the spring carries the load, and the EHA piston carries the spring
    assert rig.load_force_n(x) == pytest.approx(load, rel=1e-9, abs=1e-6)
    assert E.piston_area_m2 * (x[2] - E.area_ratio * x[3]) == pytest.approx(load, rel=1e-9, abs=1e-6)
    # one chamber sits on the accumulator (shuttle valve), no pressure below it
    assert min(x[2], x[3]) == pytest.approx(E.accumulator_pressure_pa, rel=1e-12)
    d = rig.derivative(x, holding_torque(x), 0.0)
    scale_f = max(abs(load), 1.0)
    assert abs(d[0]) < 1e-12                                  # m/s
    assert abs(d[1]) * E.mass_kg < 1e-9 * scale_f            # N of unbalanced force
    assert abs(d[2]) < 1.0 and abs(d[3]) < 1.0                # Pa/s
    assert abs(d[4]) * E.motor_inertia_kg_m2 < 1e-9           # N*m of unbalanced torque
    assert abs(d[5]) < 1e-12                                  # load-sim velocity
    assert abs(d[6]) * P.load_sim.mass_kg < 1e-9 * scale_f    # load-sim force balance
    assert abs(d[7]) < 1.0 and abs(d[8]) < 1.0 and abs(d[9]) == 0.0


@pytest.mark.parametrize("load", [0.0, 4000.0, 14000.0, -4000.0])
def test_equilibrium_holds_when_integrated(load):
    """0.2 s of the held equilibrium torque and a closed valve: nothing moves."""
    rig = Rig(P)
    x0 = rig.equilibrium(0.05, load)
    x = list(x0)
    u = holding_torque(x0)
    for _ in range(200):
        x = rig.step(x, u, 0.0)
    assert abs(x[0] - 0.05) < 1e-9
    assert abs(x[2] - x0[2]) < 10.0 and abs(x[3] - x0[3]) < 10.0
    assert rig.load_force_n(x) == pytest.approx(load, abs=1e-3)


@pytest.mark.parametrize("load", [2500.0, 3500.0])
def test_equilibrium_between_shuttle_switch_loads(load):
    rig = Rig(P)
    x = rig.equilibrium(0.05, load)
    d = rig.derivative(x, holding_torque(x), 0.0)
    assert abs(d[2]) < 1.0 and abs(d[3]) < 1.0
    y = list(x)
    for _ in range(200):
        y = rig.step(y, holding_torque(x), 0.0)
    assert abs(y[0] - 0.05) < 1e-9


# ----------------------------------------------------------------------------- lock
def test_lock_holds_position_while_the_controller_pushes(jam1):
    t = jam1["t"]
    k_lock = int(np.flatnonzero(jam1["locked"])[0])
    assert t[k_lock] == pytest.approx(LOCK_TIME_S, abs=1e-9)
    lock_pos = jam1["true_position_m"][k_lock]
    assert abs(lock_pos - 0.05) < 0.2e-3       # locked near the 50 mm hold position
    after = t >= LOCK_TIME_S
    assert np.max(np.abs(jam1["true_position_m"][after] - lock_pos)) < 1e-6
    # ... while the loop pushes: the error against the 0.25 mm sine drives the torque and the
    # piston-side pressure well beyond what holding 14 kN needs
    hold = (t >= 19.6) & (t < MOTION_START_S)
    mov = motion(jam1)
    assert np.max(jam1["pressure_a_pa"][mov]) > np.mean(jam1["pressure_a_pa"][hold]) + 5e6
    assert np.max(np.abs(jam1["torque_n_m"][mov])) > np.mean(np.abs(jam1["torque_n_m"][hold])) + 5.0
    # the load cell sees the lock, not the EHA: the spring force stays near 14 kN
    assert np.mean(jam1["true_load_force_n"][(t >= 19.6)]) == pytest.approx(JAM_LOAD_N, rel=0.05)


def test_lock_holds_at_saturation(jam5):
    """Case 5's 1 mm error saturates the hydraulics: relief pressure or torque limit is reached."""
    t = jam5["t"]
    k_lock = int(np.flatnonzero(jam5["locked"])[0])
    after = t >= LOCK_TIME_S
    assert np.max(np.abs(jam5["true_position_m"][after] - jam5["true_position_m"][k_lock])) < 1e-6
    p_max = max(jam5["pressure_a_pa"].max(), jam5["pressure_b_pa"].max())
    assert (p_max >= 0.95 * E.relief_pressure_pa
            or np.max(np.abs(jam5["torque_n_m"])) >= E.torque_limit_n_m - 1e-9)
    # the torque command never exceeds the limit
    assert np.max(np.abs(jam5["torque_n_m"])) <= E.torque_limit_n_m + 1e-12


def test_locked_flag_and_free_run(jam1, free6):
    t = jam1["t"]
    assert not jam1["locked"][t < LOCK_TIME_S - 1e-9].any()
    assert jam1["locked"][t >= LOCK_TIME_S - 1e-9].all()
    assert jam1["locked"].dtype == bool
    assert not free6["locked"].any()
    assert set(SIGNALS) <= set(free6)
    # stamps: 1 ms grid from start_s
    assert free6["t"][0] == 17.0 and len(free6["t"]) == 13000
    np.testing.assert_allclose(np.diff(free6["t"]), 1e-3, atol=1e-9)


# ----------------------------------------------------------------------------- pressures
def test_pressures_bounded_in_a_jammed_run(jam5):
    for key in ("pressure_a_pa", "pressure_b_pa"):
        p = jam5[key]
        assert p.min() >= -1.0
        # the accumulator (25 bar) keeps the low side up: no cavitation (noise is 0.02 MPa)
        assert p.min() >= 0.8 * E.accumulator_pressure_pa
        assert p.max() <= 1.1 * E.relief_pressure_pa


def test_free_run_eha_carries_the_load(free6):
    m = motion(free6)
    f_hyd = (free6["pressure_a_pa"] - E.area_ratio * free6["pressure_b_pa"]) * E.piston_area_m2
    assert np.mean(f_hyd[m]) == pytest.approx(np.mean(free6["true_load_force_n"][m]), rel=0.05)
    assert np.mean(free6["true_load_force_n"][m]) == pytest.approx(FREE_LOAD_N, rel=0.02)
    # load simulator's force loop: load cell within 2 % of the reference over the motion
    assert np.max(np.abs(free6["true_load_force_n"][m] - FREE_LOAD_N)) < 0.05 * FREE_LOAD_N
    # piston side carries the 4 kN; the rod side sits on the accumulator
    assert np.mean(free6["pressure_b_pa"][m]) == pytest.approx(E.accumulator_pressure_pa, rel=0.02)
    assert np.mean(free6["pressure_a_pa"][m]) > E.accumulator_pressure_pa + 0.5e6
    # before the load (t < 19 s) the force is ~0
    early = free6["t"] < LOAD_START_S
    assert np.max(np.abs(free6["true_load_force_n"][early])) < 50.0


def test_rig_pressure_limits_under_saturated_torque():
    """Locked rod, +-torque limit: relief caps the high side, the accumulator holds the low side."""
    rig = Rig(P)
    x = rig.equilibrium(0.05, 0.0)
    rig.engage_lock(x)
    lo, hi = [], []
    for u in (E.torque_limit_n_m, -E.torque_limit_n_m):
        for _ in range(1500):
            x = rig.step(x, u, 0.0)
            lo.append(min(x[2], x[3]))
            hi.append(max(x[2], x[3]))
        hi_p, lo_p = max(x[2], x[3]), min(x[2], x[3])
        # settled: high side just above relief (finite relief conductance), within 10 %
        assert E.relief_pressure_pa < hi_p <= 1.1 * E.relief_pressure_pa
        assert 0.8 * E.accumulator_pressure_pa < lo_p < E.accumulator_pressure_pa
        # steady flow balance: pump flow minus leakage leaves through the relief valve (high side)
        # and enters through the shuttle valve from the accumulator (low side)
        q = E.pump_displacement_m3_per_rad * abs(x[4]) - E.leakage_m3_per_s_pa * (hi_p - lo_p)
        assert hi_p == pytest.approx(E.relief_pressure_pa + q / E.relief_conductance_m3_per_s_pa, rel=1e-6)
        assert lo_p == pytest.approx(E.accumulator_pressure_pa - q / E.shuttle_conductance_m3_per_s_pa,
                                     rel=1e-6)
        # and the motor torque balances the pump's pressure torque plus friction (Eq. 3.56)
        assert abs(u) == pytest.approx(E.pump_displacement_m3_per_rad * (hi_p - lo_p)
                                       + E.motor_friction_n_m_s_per_rad * abs(x[4]), rel=1e-6)
        assert np.sign(x[4]) == np.sign(u) and (x[2] > x[3]) == (u > 0)
    assert min(lo) >= -1.0
    assert x[0] == 0.05


def test_friction_lock_holds_below_its_breakaway_then_slips_at_the_kinetic_force():
    """A constant torque ramps the piston force against the lock: the rod stays within the
    contact's give until the breakaway, then slides with the lock carrying the kinetic force.
    """
    from eha_fdd.bench.params import RigParams
    k, breakaway, ratio = 3e8, 8e3, 0.6
    rig = Rig(replace(P, rig=RigParams(lock_stiffness_n_per_m=k, lock_breakaway_n=breakaway, lock_slip_ratio=ratio)))
    x = rig.equilibrium(0.05, 0.0)
    rig.engage_lock(x)
    held, slid = [], []
    for _ in range(3000):
        x = rig.step(x, 3.0, 0.0)
        lock_force = k * (x[0] - rig.lock_position_m)
        (slid if rig.slipping else held).append((x[0] - 0.05, lock_force))
    held, slid = np.array(held), np.array(slid)
    assert len(held) and len(slid)                         # it held first, then slipped
    assert held[:, 1].max() <= breakaway * 1.05           # held: the contact's give, up to breakaway / k
    assert held[0, 0] < breakaway / k * 1.05
    np.testing.assert_allclose(slid[:, 1], ratio * breakaway, rtol=1e-9)   # sliding: the kinetic force
    assert x[0] - 0.05 > 10 * breakaway / k                 # and the rod moved on past the contact's give
    with pytest.raises(ValueError, match="contact stiffness"):
        Rig(replace(P, rig=RigParams(lock_breakaway_n=1e3)))


def test_pressure_never_negative_with_a_low_accumulator():
    p = BenchParams(plant=EhaPlantParams(accumulator_pressure_pa=0.2e6))
    rig = Rig(p)
    x = rig.equilibrium(0.05, 0.0)
    rig.engage_lock(x)
    low = []
    for u in (30.0, -30.0):
        for _ in range(1000):
            x = rig.step(x, u, 0.0)
            low.append(min(x[2], x[3]))
    assert min(low) >= -1.0


def test_rig_step_saturates_the_torque():
    rig = Rig(P)
    x0 = rig.equilibrium(0.05, 4000.0)
    over = rig.step(list(x0), 10 * E.torque_limit_n_m, 0.0)
    at = rig.step(list(x0), E.torque_limit_n_m, 0.0)
    assert over == at
    assert rig.step(list(x0), -1e6, 0.0) == rig.step(list(x0), -E.torque_limit_n_m, 0.0)


# ----------------------------------------------------------------------------- dissipation
@pytest.mark.parametrize("v0", [0.05, 1.0])
def test_unforced_rig_comes_to_rest(v0):
    """Zero torque, closed valve, no load, a kick of v0: friction and viscous losses stop it."""
    rig = Rig(P)
    x = rig.equilibrium(0.05, 0.0)
    x[1] = v0
    v = []
    for _ in range(4000):
        x = rig.step(x, 0.0, 0.0)
        v.append(abs(x[1]))
    v = np.array(v)
    env = [v[i:i + 500].max() for i in range(0, 4000, 500)]
    assert env[0] < v0                            # never faster than the kick
    assert all(b <= a for a, b in zip(env, env[1:]))
    assert env[1] < 1e-3 * v0 and env[-1] < 1e-9
    d = rig.derivative(x, 0.0, 0.0)
    assert abs(x[4]) < 1e-6                       # motor stopped too
    assert abs(d[1]) < 1e-6 and abs(d[6]) < 1e-6
    assert abs(x[0] - 0.05) < 2e-3                # it drifted, but it did not run away
    assert min(x[2], x[3]) > 0.0


# ----------------------------------------------------------------------------- convergence
@pytest.fixture(scope="module")
def substep_runs():
    """Case 5 from just before the load to just after motion start, noise-free sensors (so that a
    quantisation flip does not mask the integration error), at 2, 4, 8, 16 RK4 sub-steps.
    """
    sc = with_(table_case(5), start_s=18.9, end_s=20.6)
    return {n: simulate(sc, BenchParams(sensors=QUIET, integration=IntegrationParams(substeps=n)))
            for n in (2, 4, 8, 16)}


def test_step_size_convergence(substep_runs):
    ref = substep_runs[16]
    err_y = {n: np.max(np.abs(substep_runs[n]["true_position_m"] - ref["true_position_m"])) for n in (2, 4, 8)}
    err_u = {n: np.max(np.abs(substep_runs[n]["torque_n_m"] - ref["torque_n_m"])) for n in (2, 4, 8)}
    assert err_y[4] < err_y[2] and err_y[8] < err_y[4]
    assert err_u[4] < err_u[2] and err_u[8] < err_u[4]
    assert err_y[4] < 1e-6          # the default (4) is within 1 um of the 16-sub-step run
    assert err_u[4] < 0.01          # N*m
    # the run is not trivial: the load ramp and the lock happen in it
    assert ref["locked"][-1] and np.max(ref["true_load_force_n"]) > 0.9 * JAM_LOAD_N


def test_measured_signals_seeded_and_reproducible():
    sc = with_(table_case(6), start_s=19.9, end_s=20.2)
    a, b = simulate(sc), simulate(sc)
    for key in SIGNALS:
        np.testing.assert_array_equal(a[key], b[key])
    c = simulate(replace(sc, seed=sc.seed + 1))
    assert not np.array_equal(a["speed_rad_per_s"], c["speed_rad_per_s"])
    np.testing.assert_allclose(a["true_position_m"], c["true_position_m"], atol=5e-6)
    # quantised encoder: every measured position is a multiple of 5 um
    q = P.sensors.position_resolution_m
    np.testing.assert_allclose(a["position_m"] / q, np.round(a["position_m"] / q), atol=1e-6)


# ----------------------------------------------------------------------------- tracking
def test_tracking_error_free_and_jammed(free6, jam5):
    m = motion(free6)
    e_free = np.mean(np.abs(free6["reference_m"][m] - free6["true_position_m"][m]))
    assert 0.005e-3 <= e_free <= 0.04e-3           # thesis Table 5.2: 0.02 mm
    # the free rod follows the 2 mm peak-to-peak sine
    assert np.ptp(free6["true_position_m"][m]) == pytest.approx(2e-3, rel=0.05)
    m5 = motion(jam5)
    e_jam = np.mean(np.abs(jam5["reference_m"][m5] - jam5["true_position_m"][m5]))
    assert e_jam > 0.3e-3
    assert np.ptp(jam5["true_position_m"][m5]) < 1e-9


# ----------------------------------------------------------------------------- scenarios
def _upward_crossings(t, w):
    k = np.flatnonzero((w[:-1] < 0.0) & (w[1:] >= 0.0)) + 1
    # linear interpolation between samples
    return t[k - 1] + (t[k] - t[k - 1]) * (-w[k - 1]) / (w[k] - w[k - 1])


@pytest.mark.parametrize("n", range(1, 13))
def test_table_case_matches_thesis_table_5_1(n):
    jammed, kind, amp_mm, freq, load = THESIS_TABLE_5_1[n]
    sc = table_case(n)
    assert sc.jammed is jammed and (n % 2 == 1) is jammed
    assert sc.reference == kind
    assert sc.amplitude_m == pytest.approx(amp_mm * 1e-3, rel=1e-12)
    assert sc.frequency_hz == freq
    assert sc.load_n == load == (JAM_LOAD_N if n % 2 else FREE_LOAD_N)
    assert sc.position_m == 0.05
    assert sc.jam_s == (LOCK_TIME_S if jammed else None)
    # counterpart: the jam flips, the load and the motion stay
    cp = table_case(n, counterpart=True)
    assert cp.jammed is (not jammed)
    assert (cp.load_n, cp.reference, cp.amplitude_m, cp.frequency_hz) == (sc.load_n, sc.reference, sc.amplitude_m,
                                                                          sc.frequency_hz)
    assert cp.name != sc.name and cp.seed != sc.seed


@pytest.mark.parametrize("n", range(1, 13))
def test_table_case_references_and_timing(n):
    sc = table_case(n)
    assert sc.motion_start_s == MOTION_START_S == 20.0 and sc.load_start_s == LOAD_START_S == 19.0
    assert sc.start_s <= LOAD_START_S - 1.0        # starts at rest well before the load
    if sc.jammed:                                  # locked under full load, before the motion
        assert LOAD_START_S + LOAD_RAMP_S <= sc.jam_s < MOTION_START_S
    t = sc.start_s + 1e-3 * np.arange(int(round((sc.end_s - sc.start_s) / 1e-3)))
    r = sc.reference_m(t)
    before = t < MOTION_START_S
    assert np.all(r[before] == sc.position_m)
    after = t >= MOTION_START_S
    w = r[after] - sc.position_m
    assert abs(w[0]) < 1e-12                       # no step at motion start
    assert np.ptp(r[after]) == pytest.approx(2 * sc.amplitude_m, rel=1e-6)
    assert np.max(w) == pytest.approx(sc.amplitude_m, rel=1e-6)
    assert np.min(w) == pytest.approx(-sc.amplitude_m, rel=1e-6)
    up = _upward_crossings(t[after], w)
    duration = sc.end_s - MOTION_START_S
    assert len(up) == pytest.approx(duration * sc.frequency_hz, abs=1)
    assert np.mean(np.diff(up)) == pytest.approx(1.0 / sc.frequency_hz, abs=1e-4)
    # the largest step between 1 ms samples: a sine / triangle, not a square wave
    slope = sc.amplitude_m * 2 * np.pi * sc.frequency_hz if sc.reference == "sine" \
        else sc.amplitude_m * 4 * sc.frequency_hz
    assert np.max(np.abs(np.diff(r))) / 1e-3 == pytest.approx(slope, rel=0.01)
    # load reference: 0 before 19 s, the full load after the ramp, monotone in between
    f = sc.load_reference_n(t)
    assert np.all(f[t < LOAD_START_S] == 0.0)
    assert np.allclose(f[t >= LOAD_START_S + LOAD_RAMP_S], sc.load_n, rtol=1e-12)
    ramp = (t >= LOAD_START_S) & (t < LOAD_START_S + LOAD_RAMP_S)
    assert np.all(np.diff(f[ramp]) >= 0.0) and f[ramp].max() < sc.load_n


def test_table_case_rejects_unknown_case():
    for n in (0, 13, -1):
        with pytest.raises(ValueError):
            table_case(n)


def test_random_scenario_draws_are_pinned():
    """Seed 0 as the README's Monte-Carlo figures drew it: the ranges now live in shared constants
    (the worst-case search uses them too), the draws must not have moved.
    """
    sc, rig = random_scenario(0, jammed=True)
    assert (sc.reference, sc.amplitude_m, sc.load_n, sc.load_sine_hz, sc.jam_s) == (
        "random", 0.0001778496954787699, 11557.15616377621, 1.5942448414759975, 22.946312461594403)
    assert rig.plant.leakage_m3_per_s_pa == 2.0577702638101662e-12
    assert rig.controller.speed_integral_n_m_per_rad == 72.79029305492466
    assert rig.sensors.position_resolution_m == 3.6974070148364634e-06
    assert rig.rig.lock_stiffness_n_per_m == 42100114.45233508


def test_stress_rigs_change_what_they_name_and_leave_the_draws():
    """Each rig of STRESS_RIGS on top of a run's own spread rig: the quantities it names scaled or
    set, everything else (the scenario's draws, the rest of the rig) as random_scenario drew it.
    """
    from eha_fdd.bench.params import STRESS_RIGS
    from eha_fdd.bench.scenarios import STRESS_LOAD_SINES, stress_rig

    sc, rig = random_scenario(3, jammed=True)
    scaled = {"mass-3x": ("plant", {"mass_kg": 3.0}), "mass-10x": ("plant", {"mass_kg": 10.0}),
              "speed-noise-3x": ("sensors", {"speed_noise_rad_per_s": 3.0}),
              "seal-friction-3x": ("plant", {"coulomb_friction_n": 3.0}),
              "position-loop-2x": ("controller", {"position_gain_rad_per_s_per_m": 2.0}),
              "speed-loop-2x": ("controller", {"speed_gain_n_m_s_per_rad": 2.0, "speed_integral_n_m_per_rad": 2.0}),
              "motor-inertia-2x": ("plant", {"motor_inertia_kg_m2": 2.0}),
              "drive-torque-0.8x": ("plant", {"torque_gain": 0.8}),
              "drive-torque-1.25x": ("plant", {"torque_gain": 1.25})}
    for name in STRESS_RIGS:
        sc2, rig2 = random_scenario(3, jammed=True, stress=name)
        assert (sc2, rig2) == stress_rig(name, sc, rig)
        if name in scaled:
            part, factors = scaled[name]
            group, group2 = getattr(rig, part), getattr(rig2, part)
            for field, factor in factors.items():
                assert getattr(group2, field) == pytest.approx(factor * getattr(group, field))
            assert replace(rig2, **{part: replace(group2, **{f: getattr(group, f) for f in factors})}) == rig
            assert sc2 == sc
        elif name == "drive-lag-2ms":
            assert rig2 == replace(rig, plant=replace(rig.plant, torque_lag_s=2e-3)) and sc2 == sc
        elif name == "spring-load":
            assert rig2 == rig and replace(sc2, load_spring_n_per_m=0.0) == sc
            assert 0.0 < sc2.load_spring_n_per_m <= 3e6 and sc2.load_spring_n_per_m * sc.amplitude_m <= 6e3 + 1e-9
        else:
            assert rig2 == rig and replace(sc2, load_sine_n=sc.load_sine_n, load_sine_hz=sc.load_sine_hz) == sc
            (n_lo, n_hi), (hz_lo, hz_hi) = STRESS_LOAD_SINES[name]
            assert n_lo <= sc2.load_sine_n <= n_hi and hz_lo <= sc2.load_sine_hz <= hz_hi
    with pytest.raises(ValueError, match="stress rig 'oil-0.5x'"):
        stress_rig("oil-0.5x", sc, rig)


def test_drive_makes_its_gain_times_the_command_through_its_lag():
    """The drive's torque gain and current-loop lag (what another drive than the model's may do): at rest under
    a load the command settles at the holding torque over the gain; a lagged drive holds the same, and an
    exact drive (gain 1, no lag) is the command itself, bit for bit.
    """
    from eha_fdd.bench.simulate import BenchRun

    case = with_(table_case(2), reference="hold", end_s=20.5)
    exact = simulate(case)
    held = exact["torque_n_m"][-300:].mean()     # the last 0.3 s, after the load's ramp: the speed noise averaged
    for gain, lag_s in ((0.8, 0.0), (1.25, 0.0), (1.0, 2e-3)):
        rig = BenchParams()
        rig = replace(rig, plant=replace(rig.plant, torque_gain=gain, torque_lag_s=lag_s))
        sig = simulate(case, rig)
        assert sig["torque_n_m"][-300:].mean() == pytest.approx(held / gain, rel=5e-3)
        assert np.abs(sig["true_position_m"][-1] - exact["true_position_m"][-1]) < 20e-6
    run = BenchRun(with_(case, end_s=17.5))
    for _ in range(100):
        row = run.step()
        assert run.drive_torque_n_m == row[SIGNALS.index("torque_n_m")]
    lagged = BenchRun(case, replace(BenchParams(), plant=replace(EhaPlantParams(), torque_lag_s=2e-3)))
    command, torque = np.array([(lagged.step()[SIGNALS.index("torque_n_m")], lagged.drive_torque_n_m)
                                for _ in range(300)]).T
    assert np.std(np.diff(torque)) < 0.6 * np.std(np.diff(command))     # the lag smooths the speed loop's noise


def test_spring_load_follows_the_rod():
    """A spring-like load: the load simulator's force follows the rod's excursion from the run's centre by the
    load's stiffness (within its force loop's tracking), on top of the constant load.
    """
    k_n_per_m = 2e6
    case = with_(table_case(6), load_spring_n_per_m=k_n_per_m)   # 1 mm sine at 0.5 Hz, free at 4 kN
    sig = simulate(case)
    late = sig["t"] > 22.0
    excursion_m = sig["true_position_m"][late] - case.position_m
    expected_n = case.load_n + k_n_per_m * excursion_m
    assert np.ptp(sig["true_load_force_n"][late]) > 3e3
    assert np.abs(sig["true_load_force_n"][late] - expected_n).max() < 0.1 * k_n_per_m * case.amplitude_m


def test_calibration_on_bench_runs_is_that_of_their_whole_outputs():
    """calibrate_on_bench keeps only the armed indicators and the CUSUM excursions of each run (so
    that hundreds of runs fit in memory): the thresholds are those of the runs' whole outputs.
    """
    from eha_fdd.engine import Engine
    from eha_fdd.studies.evaluation import SIMULATED, calibrate_on_bench
    from eha_fdd.studies.false_alarms import CUSUMS, calibrated, excursion_maxima
    from eha_fdd.studies.table import detect
    from eha_fdd.bench.simulate import simulate_many

    params = DetectorParams()
    got, report = calibrate_on_bench(params, 2, 40, engine=Engine("local", 1), stress="load-sines-3-6kn")
    thesis = replace(params, detection=replace(params.detection, method="thesis"))
    outs = [detect(sig, thesis) for sig in simulate_many(
        [random_scenario(s, False, stress="load-sines-3-6kn") for s in (40, 41)], signals=SIMULATED)]
    hours = sum(int(o["armed"].sum()) for o in outs) * params.detection.sample_time_s / 3600
    excursions = {tau: np.concatenate([excursion_maxima(o[f]) for o in outs]) for f, tau in CUSUMS}
    want, want_report = calibrated(params, outs, excursions, hours)
    assert got == want and report == want_report
    assert got.detection.cusum_threshold_n_s != params.detection.cusum_threshold_n_s   # chosen, not kept


def test_an_unstable_rig_is_refused_once_its_rod_leaves_the_stroke():
    """Half the oil's bulk modulus makes some spread rigs' loops diverge (kilometres, kilobar): the
    bench says so in one line instead of handing a detector a rod 700 km out.
    """
    from eha_fdd.core.spec import ParameterError

    base = BenchParams()
    soft = replace(base, plant=replace(base.plant, bulk_modulus_pa=0.5 * base.plant.bulk_modulus_pa))
    sc, rig = random_scenario(20002, jammed=False, base=soft)
    with pytest.raises(ParameterError, match=r"run 'random20002-free' \(seed 20002\): the rod left the 200 mm "
                       r"stroke .* by stamp 20\.000 s\): its rig parameters make the simulated loop unstable"):
        simulate(sc, rig)


def test_sawtooth_is_a_symmetric_triangle():
    sc = table_case(9)          # 0.5 mm, 0.5 Hz
    t = 20.0 + 1e-3 * np.arange(2001)
    w = (sc.reference_m(t) - sc.position_m) / sc.amplitude_m
    # rises 0 -> 1 over a quarter period, falls to -1 by 3/4, back to 0 at a full period
    np.testing.assert_allclose(w[[0, 500, 1000, 1500, 2000]], [0.0, 1.0, 0.0, -1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(w[250], 0.5, atol=1e-9)


# ----------------------------------------------------------------------------- Table 5.2/5.3
@pytest.fixture(scope="module")
def table_results():
    return run_table(DetectorParams(), BenchParams(), counterparts=True, workers=2)


def test_table_all_24_cases_classified(table_results):
    names = [r.name for r in table_results]
    assert names == [f"case{n}" for n in range(1, 13)] + [f"case{n}-counterpart" for n in range(1, 13)]
    wrong = [r.name for r in table_results if not r.correct]
    assert wrong == []
    for r in table_results:
        sc = table_case(int(r.name[4:].split("-")[0]), counterpart=r.name.endswith("counterpart"))
        assert r.jammed is sc.jammed and r.load_n == sc.load_n
        if r.jammed:
            assert r.detection_s is not None and 0.0 < r.detection_s < 1.0, r
        else:
            assert r.detection_s is None, r


def test_table_indicators_separate_jam_from_load(table_results):
    """Both indicators must separate: a jam at 4 kN and a free run at 14 kN included."""
    d = DetectorParams().detection
    jam = [r for r in table_results if r.jammed]
    free = [r for r in table_results if not r.jammed]
    assert min(r.max_error_mean_m for r in jam) > d.error_threshold_m
    assert min(r.max_variance for r in jam) > d.variance_threshold_n2_per_s2
    assert max(r.max_error_mean_m for r in free) < d.error_threshold_m
    # free tracking error over the motion phase: order of the thesis's 0.02-0.025 mm
    assert all(5e-6 < r.max_error_mean_m < 0.1e-3 for r in free)


def test_case_result_correct_rule():
    assert CaseResult("a", True, 0, 0, 0, 0.3).correct
    assert not CaseResult("a", True, 0, 0, 0, -0.1).correct     # raised before the motion
    assert not CaseResult("a", True, 0, 0, 0, None).correct
    assert CaseResult("a", False, 0, 0, 0, None).correct
    assert not CaseResult("a", False, 0, 0, 0, 2.0).correct


# ----------------------------------------------------------------------------- calibrate
def test_calibrate_factor_times_armed_max():
    o1 = {"variance_n2_per_s2": np.array([np.nan, 1e12, 2.0, 5.0, 3.0]),
          "error_mean_m": np.array([9.0, 9.0, 1e-5, 2e-5, 1.5e-5])}
    o2 = {"variance_n2_per_s2": np.array([1e9, 4.0, 7.0, np.nan]),
          "error_mean_m": np.array([1.0, 3e-5, 1e-5, 1e-5])}
    a1 = np.array([False, False, True, True, True])
    a2 = np.array([False, True, True, True])
    for o, travel, push in ((o1, [0.0, 1.0, 2e-4, 0.0, 5e-5], [0.0, 9e9, 3e3, 8e3, 9e3]),
                            (o2, [1.0, 1.5e-4, 0.0, 0.0], [9e9, 1e3, 7e3, 7e3])):
        o["stall_travel_m"], o["stall_push_n"] = np.array(travel), np.array(push)
    tau_v, tau_e, tau_p, report = calibrate([o1, o2], [a1, a2], travel_threshold_m=1e-4)
    assert tau_p == pytest.approx(1.25 * 3e3)    # only armed samples whose travel reached 0.1 mm
    assert report["max_push_with_travel_n"] == 3e3
    assert calibrate([o1], [a1], travel_threshold_m=1.0)[2] is None   # travel never there: no figure
    assert tau_v == pytest.approx(3.0 * 7.0)
    assert tau_e == pytest.approx(1.25 * 3e-5)
    assert report["nominal_runs"] == 2
    assert report["max_variance_n2_per_s2"] == 7.0 and report["max_error_mean_m"] == 3e-5
    tau_v, tau_e, _, _ = calibrate([o1], [a1], variance_factor=2.0, error_factor=1.5)
    assert (tau_v, tau_e) == (pytest.approx(10.0), pytest.approx(3e-5))


def test_calibrate_needs_a_run():
    with pytest.raises(ValueError):
        calibrate([], [])


def test_evaluation_summary_counts_early_flags_and_delays_from_the_demand():
    """A flag before the lock is a false alarm even in a jammed run; delays are counted both from
    the lock and from the first demand after it; the failure lines name both.
    """
    from eha_fdd.studies.evaluation import RunResult, failure_features, summarise

    def run(seed, jammed, flag_s, demand_s=None, jam_s=20.0):
        delay = None if flag_s is None or not jammed else flag_s - jam_s
        return RunResult(seed=seed, jammed=jammed, detectable=demand_s is not None, reference="sine",
                         amplitude_mm=1.0, frequency_hz=1.0, load_kn=0.0, load_sine_kn=0.0,
                         lock_stiffness_n_per_m=0.0, jam_s=jam_s if jammed else None, demand_s=demand_s,
                         flag_s=flag_s, delay_s=delay,
                         demand_delay_s=None if flag_s is None or demand_s is None else flag_s - demand_s,
                         margin=2.0 if flag_s else 0.5, max_variance=0.0, max_error_mm=0.0, max_flow_mm_s=0.0,
                         duration_s=11.0)

    runs = [run(1, True, 20.8, demand_s=20.6), run(2, True, 19.0), run(3, False, None), run(4, True, None, 20.1)]
    s = summarise(runs)
    assert (s["detectable_jams"], s["false_alarms"], s["missed"]) == (2, 1, [4])
    assert s["delay_max_s"] == pytest.approx(0.8) and s["demand_delay_max_s"] == pytest.approx(0.2)
    assert s["max_free_margin"] == 0.5
    lines = failure_features(runs)
    assert any(line.startswith("FALSE ALARM: seed 2 jammed") for line in lines)
    assert any(line.startswith("SLOW: seed 1") and "0.200 s after the demand" in line for line in lines)
