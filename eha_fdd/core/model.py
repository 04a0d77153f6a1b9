"""Linear models of the EHA and the load simulator (Chapter 3), built in SI.

The matrices printed in the thesis (Eq. 5.3-5.4, 5.10-5.11) mix units; they are
kept at the bottom of this module as a documented reference only, and
``test/test_model.py`` shows how they differ from the SI model. Never build from them.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .params import EhaParams, LoadSimParams


class LinearModel(NamedTuple):
    """Continuous-time x' = A x + B u, y = C x, with named signals."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def poles(self) -> np.ndarray:
        """Open-loop eigenvalues, sorted by real part then imaginary part (rad/s)."""
        return np.sort_complex(np.linalg.eigvals(self.A))


EHA_STATES = ("position_m", "velocity_m_per_s", "load_pressure_pa", "motor_speed_rad_per_s")
EHA_INPUTS = ("torque_n_m", "disturbance_n")
EHA_OUTPUTS = ("position_m", "motor_speed_rad_per_s")


def eha_model(p: EhaParams) -> LinearModel:
    """Pump-controlled EHA, Eq. 3.56-3.60 (matrix Eq. 3.67-3.68), single-chamber pressure dynamics.

    Disturbance force is positive when it opposes positive motion (Eq. 3.57).
    """
    m, b, ap = p.mass_kg, p.viscous_friction_n_s_per_m, p.piston_area_m2
    c, dp, h = p.capacitance_m3_per_pa, p.pump_displacement_m3_per_rad, p.leakage_m3_per_s_pa
    j, bm = p.motor_inertia_kg_m2, p.motor_friction_n_m_s_per_rad
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -b / m, ap / m, 0.0],        # Eq. 3.57-3.58
        [0.0, -ap / c, -h / c, dp / c],    # Eq. 3.59
        [0.0, 0.0, -dp / j, -bm / j],      # Eq. 3.56 (torque = k_T i_q: the command times torque_gain)
    ])
    B = np.array([
        [0.0, 0.0],
        [0.0, -1.0 / m],
        [0.0, 0.0],
        [p.torque_gain / j, 0.0],
    ])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])  # Eq. 5.9
    return LinearModel(A, B, C, EHA_STATES, EHA_INPUTS, EHA_OUTPUTS)


class LoadSimLinearisation(NamedTuple):
    """Coefficients of the load flow equation Eq. 3.36-3.40 at zero spool opening, SI."""

    capacitance_m3_per_pa: float     # C, Eq. 3.39
    effective_area_m2: float         # A, Eq. 3.40
    flow_gain_m3_per_s: float        # K_q, Eq. 3.37 (per unit valve command)
    flow_pressure_m3_per_s_pa: float  # K_c, Eq. 3.38 (zero at x_v0 = 0)


def load_sim_linearisation(p: LoadSimParams) -> LoadSimLinearisation:
    """Linearise Eq. 3.7-3.10 at x_p = 0, x_v0 = 0, p_L = 0 (Eq. 3.21-3.22, 3.29-3.30, 3.37-3.40)."""
    a = p.rod_area_m2 / p.piston_area_m2                       # Eq. 3.16
    ratio = p.volume_a0_m3 / p.volume_b0_m3                    # V_A / V_B at mid stroke
    p_a0 = a ** 3 * p.supply_pressure_pa / (1 + a ** 3)        # Eq. 3.21, p_L = 0
    p_b0 = a ** 2 * p.supply_pressure_pa / (1 + a ** 3)        # Eq. 3.22, p_L = 0
    k_qa = p.valve_flow_gain_m3_per_s_sqrt_pa * math.sqrt(p.supply_pressure_pa - p_a0)  # Eq. 3.29
    k_qb = p.valve_flow_gain_m3_per_s_sqrt_pa * math.sqrt(p_b0)                          # Eq. 3.30
    return LoadSimLinearisation(
        capacitance_m3_per_pa=p.volume_a0_m3 / p.bulk_modulus_pa,
        effective_area_m2=(1 + a ** 2 * ratio) * p.piston_area_m2,
        flow_gain_m3_per_s=k_qa + a * ratio * k_qb,
        flow_pressure_m3_per_s_pa=0.0,
    )


def load_sim_model(p: LoadSimParams) -> LinearModel:
    """Valve-controlled load simulator, Eq. 3.50-3.55 (states x_p, x_p', p_L, x_v; inputs F_d, u)."""
    lin = load_sim_linearisation(p)
    m, b, ap = p.mass_kg, p.viscous_friction_n_s_per_m, p.piston_area_m2
    c, tv = lin.capacitance_m3_per_pa, p.valve_time_constant_s
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -b / m, ap / m, 0.0],                                        # Eq. 3.51
        [0.0, -lin.effective_area_m2 / c, -lin.flow_pressure_m3_per_s_pa / c,
         lin.flow_gain_m3_per_s / c],                                       # Eq. 3.52
        [0.0, 0.0, 0.0, -1.0 / tv],                                        # Eq. 3.53
    ])
    B = np.array([[0.0, 0.0], [-1.0 / m, 0.0], [0.0, 0.0], [0.0, 1.0 / tv]])
    C = np.array([[1.0, 0.0, 0.0, 0.0]])                                   # Eq. 3.55
    return LinearModel(A, B, C,
                       ("position_m", "velocity_m_per_s", "load_pressure_pa", "spool"),
                       ("disturbance_n", "valve_command"), ("position_m",))


# --- As printed in the thesis: reference only (mixed units, see module docstring) ---
THESIS_EQ_5_10_A = np.array([
    [0.0, 1.0, 0.0, 0.0],
    [0.0, -673.07, 302072.645, 0.0],
    [0.0, -9.35, 0.0, 0.4408],
    [0.0, 0.0, -5369.86, -2.39],
])
THESIS_EQ_5_11_B = np.array([[0.0, 0.0], [-0.107, 0.0], [0.0, 0.0], [0.0, 342.465]])  # columns F_d, u
THESIS_EQ_5_12_POLES = np.array([0.0, -336.26 + 1646.9j, -336.26 - 1646.9j, -2.9594])
THESIS_EQ_5_14_L = np.array([[30.0, 0.5], [2.25e5, 125.0], [1.2e3, 0.1], [3.2e2, 20.0]])
THESIS_EQ_5_3_A = np.array([
    [0.0, 1.0, 0.0, 0.0],
    [0.0, -2.168, 942.47, 0.0],
    [0.0, -19.78, 0.0, 452.66],
    [0.0, 0.0, 0.0, -500.0],
])
# Eq. 5.7 as printed: two columns for the single output of Eq. 5.2 (see observers.design_load_sim_observer)
THESIS_EQ_5_7_L = np.array([[-0.0179, 1.4720e-5], [-0.0034, 2.5707e-6], [-0.0244, 5.9680e-7],
                            [-0.0035, -1.0014e-6]])
