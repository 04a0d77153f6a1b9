"""The SI models of Chapter 3, and exactly how the matrices printed in Chapter 5 relate to them.

The printed matrices (Eq. 5.3, 5.10-5.12) are NOT the SI model in other units: entry by entry
they use different unit systems, and two entries match no unit choice. The tests below pin
each relation to the tolerance it actually holds to, so that nobody "fixes" the SI model back
towards the printed numbers. Summary for the EHA (Eq. 5.10-5.11), states [x, x', p_L, w]:

  row 2  velocity in mm/s, pressure in MPa, and a mass of 9.36 kg (Table 3.3 says 9.6 kg):
         -673.07 = -b/9.36, 302072.645 = A_p[mm^2]/9.36 * 1e3 (1e-7), but the disturbance
         entry -0.107 = -1/9.36 is in m/s^2 per N, 1000x too small for a mm/s row.
  row 3  pressure in MPa, velocity in mm/s, motor speed in rpm:
         -9.35 = -A_p/C (3e-4), 0.4408 = (8000 mm^3/rev / 60)/C (1e-4).
  row 4  motor speed in rad/s: 342.465 = 1/J' with J' rounded to 2.92e-3 (1e-3);
         -2.39 = -b_M/J' with the motor friction only (pump friction 0.035 left out, 2e-3);
         -5369.86 matches no unit choice (it is 15.68 N*m/MPa / J', 12.3x the real D_p).
  poles  the printed hydraulic pair is the SI pair with m = 9.36 kg (2e-4); the printed
         motor pole -2.96 comes from the b_M-only friction, the SI one is -14.80.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from eha_fdd.core.model import (THESIS_EQ_5_3_A, THESIS_EQ_5_10_A, THESIS_EQ_5_11_B,
                                THESIS_EQ_5_12_POLES, eha_model, load_sim_linearisation,
                                load_sim_model)
from eha_fdd.core.params import EhaParams, LoadSimParams

MM, MPA = 1e3, 1e6        # m -> mm, 1/Pa -> 1/MPa
RPM = 2 * math.pi / 60    # rad/s per rpm
P = EhaParams()
A_SI, B_SI = eha_model(P).A, eha_model(P).B
PA, PB = THESIS_EQ_5_10_A, THESIS_EQ_5_11_B
MASS_PRINTED = 9.36       # kg: the mass the printed row 2 was computed with


def rel(a, b):
    return abs(a - b) / abs(b)


# --- the SI EHA model ----------------------------------------------------------------
def test_eha_open_loop_poles():
    poles = eha_model(P).poles()
    want = np.array([-327.9 - 1626.9j, -327.9 + 1626.9j, -14.80, 0.0])
    assert abs(poles[3]) < 1e-6                      # the position integrator
    for got, w in zip(poles[:3], want[:3]):
        assert abs(got - w) <= 0.005 * abs(w), (got, w)
    # conjugate pair and a real motor pole
    assert poles[0] == np.conj(poles[1]) and poles[2].imag == 0.0


def test_eha_model_entries_are_the_physics_in_si():
    m, b, ap = 9.6, 6300.0, 2.8274e-3
    c, dp, j, bm = 3.025e-13, 8e-6 / (2 * math.pi), 27.3e-4 + 1.93e-4, 0.042
    want_a = np.array([[0, 1, 0, 0],
                       [0, -b / m, ap / m, 0],
                       [0, -ap / c, 0, dp / c],
                       [0, 0, -dp / j, -bm / j]])
    want_b = np.array([[0, 0], [0, -1 / m], [0, 0], [1 / j, 0]])
    np.testing.assert_allclose(A_SI, want_a, rtol=1e-12)
    np.testing.assert_allclose(B_SI, want_b, rtol=1e-12)
    np.testing.assert_array_equal(eha_model(P).C, [[1, 0, 0, 0], [0, 0, 0, 1]])


def test_eha_equilibrium_under_load():
    """At rest under a load F: p_L = F/A_p, motor torque = D_p p_L, motor speed 0 (H = 0)."""
    model = eha_model(P)
    f = 14e3
    p_l = f / P.piston_area_m2
    u = P.pump_displacement_m3_per_rad * p_l
    x = np.array([0.01, 0.0, p_l, 0.0])
    xdot = model.A @ x + model.B @ np.array([u, f])
    np.testing.assert_allclose(xdot, 0.0, atol=1e-9 * p_l)
    assert u == pytest.approx(6.3045, rel=1e-4)       # 14 kN needs 6.3 N*m


def test_leakage_enters_the_pressure_row_only():
    h = 2e-13
    a = eha_model(EhaParams(leakage_m3_per_s_pa=h)).A
    diff = a - A_SI
    assert diff[2, 2] == pytest.approx(-h / P.capacitance_m3_per_pa)
    diff[2, 2] = 0.0
    assert not diff.any()


def test_closed_loop_of_the_test_controller_is_stable(sim):
    """The controller of conftest.simulate (used by the observer and pipeline tests)."""
    poles = np.linalg.eigvals(sim.closed_loop_matrix())
    assert poles.real.max() < -5.0


# --- printed Eq. 5.10-5.11 against the SI model, entry by entry ------------------------
def test_printed_row2_is_mm_per_s_and_mpa_with_mass_9_36():
    # -b/m is unit-free (1/s): the printed value is 2.5 % off 6300/9.6 but exact with 9.36 kg
    assert rel(A_SI[1, 1], -656.25) < 1e-12
    assert rel(PA[1, 1], -6300.0 / MASS_PRINTED) < 2e-5
    assert rel(PA[1, 1] / A_SI[1, 1], 9.6 / MASS_PRINTED) < 2e-5
    # A_p/m: SI m/s^2 per Pa  x1e3 (mm)  x1e6 (per MPa) = 294 520.8; printed 302 072.645,
    # which is A_p/m with m = 9.36 kg to 1.5e-8
    si_mm_mpa = A_SI[1, 2] * MM * MPA
    assert si_mm_mpa == pytest.approx(294520.83, rel=1e-7)
    assert rel(PA[1, 2], 2827.4 / MASS_PRINTED * 1e3) < 1e-7
    assert rel(PA[1, 2] / si_mm_mpa, 9.6 / MASS_PRINTED) < 1e-7
    # ... and it is not in m/s (294.5) -- the velocity state of the printed model is mm/s
    assert rel(PA[1, 2], A_SI[1, 2] * MPA) > 100


def test_printed_disturbance_entry_is_m_per_s2_not_mm_per_s2():
    # -0.107 = -1/m (m = 9.36, printed to 3 digits) in m/s^2 per N
    assert rel(PB[1, 0], -1.0 / MASS_PRINTED) < 2e-3
    assert rel(PB[1, 0], B_SI[1, 1]) > 0.02           # not 1/9.6 either
    # row 2 is in mm/s, so a consistent entry would be 1000x larger: -106.8 mm/s^2 per N
    assert rel(PB[1, 0] * MM, -1e3 / MASS_PRINTED) < 2e-3
    assert abs(PB[1, 0]) < 1e-2 * abs(PA[1, 2] / 2827.4)  # 1/m vs A_p/m per mm^2 of area


def test_printed_row3_is_mpa_mm_per_s_and_rpm():
    # -A_p/C: SI Pa/s per m/s  x1e-6 (MPa)  x1e-3 (per mm/s) = -9.3468; printed -9.35
    assert A_SI[2, 1] / MPA / MM == pytest.approx(-2827.4 / 302.5, rel=1e-12)
    assert rel(PA[2, 1], A_SI[2, 1] / MPA / MM) < 5e-4
    # D_p/C: 4.209 MPa/s per rad/s in SI; printed 0.4408 only with speed in rpm
    si_per_rad = A_SI[2, 3] / MPA
    assert si_per_rad == pytest.approx(4.2091, rel=1e-4)
    assert rel(PA[2, 3], si_per_rad * RPM) < 1e-4
    assert rel(PA[2, 3], 8000.0 / 60.0 / 302.5) < 1e-4   # 8000 mm^3/rev / 60 s/min / C
    assert si_per_rad / PA[2, 3] == pytest.approx(60 / (2 * math.pi), rel=1e-4)  # not rad/s


def test_printed_row4_input_is_rad_per_s_with_rounded_inertia():
    # 1/J': SI 342.114 (J' = 2.923e-3); printed 342.465 = 1/2.92e-3 exactly
    assert B_SI[3, 0] == pytest.approx(342.114, rel=1e-5)
    assert rel(PB[3, 1], 1.0 / 2.92e-3) < 5e-6
    assert rel(PB[3, 1], B_SI[3, 0]) < 1.5e-3
    # with the rpm speed of row 3 it would have to be 1/J' / RPM = 3267
    assert (B_SI[3, 0] / RPM) / PB[3, 1] > 9


def test_printed_motor_friction_is_the_motor_alone():
    # SI: -(b_M + b_p)/J' = -14.37. Printed -2.39 = -b_M/J' = -0.007/2.923e-3 = -2.3948,
    # i.e. the pump friction 0.035 N*m*s/rad was left out (consistent, not proven).
    assert A_SI[3, 3] == pytest.approx(-0.042 / 2.923e-3, rel=1e-12)
    assert A_SI[3, 3] / PA[3, 3] > 5.9                 # 6.0x
    assert rel(PA[3, 3], -0.007 / P.motor_inertia_kg_m2) < 3e-3


def test_printed_pressure_to_motor_entry_matches_no_unit_choice():
    dp_rad = P.pump_displacement_m3_per_rad
    candidates = {
        "rad/s, MPa": dp_rad * MPA / P.motor_inertia_kg_m2,                 # 435.6
        "rpm, MPa": dp_rad * MPA / P.motor_inertia_kg_m2 / RPM,             # 4159.6
        "8 cm^3/rad, rad/s, MPa": 8e-6 * MPA / P.motor_inertia_kg_m2,       # 2736.9
        "8 cm^3/rad, rpm, MPa": 8e-6 * MPA / P.motor_inertia_kg_m2 / RPM,   # 26136
    }
    for name, value in candidates.items():
        assert rel(-PA[3, 2], value) > 0.2, name
    # What it is: 15.68 N*m per MPa over the rounded J' -- 12.3x the displacement's torque
    assert rel(-PA[3, 2] / PB[3, 1], 15.68) < 1e-5
    assert (-PA[3, 2] / PB[3, 1]) / (dp_rad * MPA) == pytest.approx(12.32, rel=1e-3)
    # the pump coupling product A[2,3] A[3,2] (1/s^2, unit-free if consistent) is 29 % too big
    assert (PA[2, 3] * PA[3, 2]) / (A_SI[2, 3] * A_SI[3, 2]) == pytest.approx(1.291, rel=1e-3)


# --- printed poles Eq. 5.12 --------------------------------------------------------------
def test_printed_poles_are_those_of_the_printed_matrix():
    got = np.sort_complex(np.linalg.eigvals(PA))
    want = np.sort_complex(THESIS_EQ_5_12_POLES)
    for g, w in zip(got, want):
        assert abs(g - w) <= max(3e-3 * abs(w), 1e-9), (g, w)


def test_printed_poles_vs_si_hydraulic_pair_within_3pct_motor_pole_not():
    si = eha_model(P).poles()
    pr = np.sort_complex(THESIS_EQ_5_12_POLES)
    pair_si, pair_pr = si[1], pr[1]            # upper members of the pair
    assert pair_pr.imag > 0 and pair_si.imag > 0
    assert rel(pair_si.real, pair_pr.real) < 0.03     # 327.9 vs 336.3: 2.5 %
    assert rel(pair_si.imag, pair_pr.imag) < 0.03     # 1626.9 vs 1646.9: 1.2 %
    assert rel(abs(pair_si), abs(pair_pr)) < 0.03
    assert rel(pair_si.real, pair_pr.real) > 0.01     # ... but they do differ
    motor_si, motor_pr = si[2].real, pr[2].real
    assert motor_si == pytest.approx(-14.80, rel=5e-3)
    assert motor_pr == pytest.approx(-2.96, rel=5e-3)
    assert motor_si / motor_pr > 4.5


def test_printed_hydraulic_pair_is_the_si_model_with_mass_9_36():
    pair = eha_model(EhaParams(mass_kg=MASS_PRINTED)).poles()[1]
    assert abs(pair - THESIS_EQ_5_12_POLES[1]) < 2e-4 * abs(pair)
    # and the printed motor pole comes from the b_M-only friction (the odd -5369.86 shifts it 4 %)
    motor = eha_model(EhaParams(mass_kg=MASS_PRINTED, motor_friction_n_m_s_per_rad=0.007)).poles()[2]
    assert rel(motor.real, THESIS_EQ_5_12_POLES[3].real) < 0.05


# --- load simulator -------------------------------------------------------------------------
def test_load_sim_linearisation_in_thesis_units():
    lin = load_sim_linearisation(LoadSimParams())
    c_mm3_per_mpa = lin.capacitance_m3_per_pa * 1e9 * MPA
    a_mm2 = lin.effective_area_m2 * 1e6
    kq_mm3_s = lin.flow_gain_m3_per_s * 1e9
    assert c_mm3_per_mpa == pytest.approx(325200 / 1300, rel=1e-12)   # V_A/beta = 250.15
    assert rel(c_mm3_per_mpa, 250.15) < 1e-4
    assert rel(a_mm2, 4948.0) < 1e-4                                  # (1 + a^2 V_A/V_B) A_p
    assert rel(kq_mm3_s, 113220.0) < 1e-4
    assert lin.flow_pressure_m3_per_s_pa == 0.0                       # K_c = 0 at x_v0 = 0
    # Eq. 5.3 row 3 (mm/s, MPa): A/C = 19.78 and K_q/C = 452.66
    assert rel(a_mm2 / c_mm3_per_mpa, 19.78) < 1e-3
    assert rel(kq_mm3_s / c_mm3_per_mpa, 452.66) < 1e-3
    assert rel(-THESIS_EQ_5_3_A[2, 1], a_mm2 / c_mm3_per_mpa) < 1e-3
    assert rel(THESIS_EQ_5_3_A[2, 3], kq_mm3_s / c_mm3_per_mpa) < 1e-3


def test_load_sim_printed_row2_is_m_per_s_with_friction_per_metre():
    """Eq. 5.3 row 2 is in m/s and MPa (942.47 = A_p/m_p) with b_p = 6.5 N*s/m, where Table 3.1
    says 6.5 N*s/mm: the printed damping is 1000x too small, and the row is 1000x off row 3.
    """
    a = load_sim_model(LoadSimParams()).A
    assert rel(THESIS_EQ_5_3_A[1, 2], a[1, 2] * MPA) < 1e-5            # m/s^2 per MPa
    assert rel(THESIS_EQ_5_3_A[1, 1], a[1, 1] / 1000.0) < 1e-3         # -2.168 vs -2166.7
    assert THESIS_EQ_5_3_A[3, 3] == a[3, 3] == -500.0                   # 1/T_v
    # Consequence: the printed pair (Eq. 5.5: -1.08 +- 136.54j) is the SI pair scaled by
    # 1/sqrt(1000) in frequency and 1/1000 in damping.
    si = next(p for p in load_sim_model(LoadSimParams()).poles() if p.imag > 0)
    pr = next(p for p in np.linalg.eigvals(THESIS_EQ_5_3_A) if p.imag > 0)
    assert rel(abs(si) / abs(pr), math.sqrt(1000.0)) < 1e-3
    assert rel(si.real / pr.real, 1000.0) < 2e-3
    assert rel(pr.imag, 136.54) < 1e-3
