"""Run a scenario on the rig at the fixed 1 ms step: controllers, plant, sensors."""
from __future__ import annotations

import numpy as np

from ..core.model import load_sim_linearisation
from .params import BenchParams
from .plant import Rig
from .scenarios import Scenario


class RigController:
    """Discrete controllers of the rig, sampled at 1 kHz.

    EHA: speed command = K_p e + feed-forward of the reference velocity (no position
    integral: Section 5.3 cancels it), then the drive's PI speed loop -> torque.
    Load simulator: PI force loop plus feed-forward of the EHA rod velocity.
    """

    def __init__(self, p: BenchParams, sample_time_s: float):
        self.c, self.t = p.controller, sample_time_s
        self.ff_gain = p.plant.piston_area_m2 / p.plant.pump_displacement_m3_per_rad  # (rad/s) per (m/s)
        lin = load_sim_linearisation(p.load_sim)
        self.ls_ff = lin.effective_area_m2 / lin.flow_gain_m3_per_s  # V per (m/s) of rod motion
        self.torque_limit = p.plant.torque_limit_n_m
        self.valve_max = p.rig.valve_max_v
        self.speed_int = 0.0
        self.force_int = 0.0
        self.prev_ref: float | None = None
        self.prev_pos: float | None = None
        self.rod_velocity = 0.0

    def preload(self, torque_n_m: float) -> None:
        """Start with the speed integrator holding ``torque_n_m`` (a rig already under control)."""
        self.speed_int = torque_n_m

    def step(self, ref_m: float, pos_m: float, speed: float, force_ref_n: float, force_n: float):
        c, t = self.c, self.t
        ref_rate = 0.0 if self.prev_ref is None else (ref_m - self.prev_ref) / t
        self.prev_ref = ref_m
        w_ref = c.position_gain_rad_per_s_per_m * (ref_m - pos_m) + c.feedforward * self.ff_gain * ref_rate
        err = w_ref - speed
        self.speed_int += c.speed_integral_n_m_per_rad * err * t
        lim = self.torque_limit
        self.speed_int = min(max(self.speed_int, -lim), lim)       # anti-windup
        torque = min(max(c.speed_gain_n_m_s_per_rad * err + self.speed_int, -lim), lim)
        # rod velocity for the load simulator's feed-forward: 50 Hz-filtered position difference
        if self.prev_pos is not None:
            raw = (pos_m - self.prev_pos) / t
            self.rod_velocity += (1.0 - np.exp(-2 * np.pi * 50.0 * t)) * (raw - self.rod_velocity)
        self.prev_pos = pos_m
        ferr = force_ref_n - force_n
        self.force_int += c.force_integral_v_per_n_s * ferr * t
        self.force_int = min(max(self.force_int, -self.valve_max), self.valve_max)
        # rod extending: the load simulator must retract (x_v < 0) to keep the spring force
        valve = c.force_gain_v_per_n * ferr + self.force_int - self.ls_ff * self.rod_velocity
        return torque, min(max(valve, -self.valve_max), self.valve_max)


SIGNALS = ("t", "reference_m", "position_m", "speed_rad_per_s", "torque_n_m", "load_force_n",
           "true_position_m", "true_load_force_n", "pressure_a_pa", "pressure_b_pa",
           "load_sim_position_m", "valve_command", "load_sim_pressure_a_pa", "load_sim_pressure_b_pa",
           "locked")


def simulate(scenario: Scenario, params: BenchParams | None = None,
             sample_time_s: float = 0.001) -> dict[str, np.ndarray]:
    """Simulate ``scenario``; return the sampled signals of ``SIGNALS`` (SI; measured unless 'true_').

    Stamps run from ``scenario.start_s`` in steps of ``sample_time_s``. The plant
    starts at rest at the scenario's position; the torque command sampled at k is
    the controller's output from the measurements at k, held over [k, k+1).
    """
    p = params or BenchParams()
    rig = Rig(p, sample_time_s)
    ctl = RigController(p, sample_time_s)
    rng = np.random.default_rng(scenario.seed)
    n = int(round((scenario.end_s - scenario.start_s) / sample_time_s))
    t = scenario.start_s + sample_time_s * np.arange(n)
    ref = scenario.reference_m(t)
    fref = scenario.load_reference_n(t)
    s = p.sensors
    noise_y = rng.normal(0.0, 1.0, n) * s.position_noise_m
    noise_w = rng.normal(0.0, 1.0, n) * s.speed_noise_rad_per_s
    noise_f = rng.normal(0.0, 1.0, n) * s.force_noise_n
    noise_p = rng.normal(0.0, 1.0, (4, n)) * s.pressure_noise_pa
    q = s.position_resolution_m
    x = rig.equilibrium(scenario.position_m)
    ctl.preload(p.plant.pump_displacement_m3_per_rad * (x[2] - x[3]) + p.plant.motor_friction_n_m_s_per_rad * x[4])
    out = np.empty((len(SIGNALS), n))
    jam_k = n if scenario.jam_s is None else int(np.searchsorted(t, scenario.jam_s))
    ref_l, fref_l = ref.tolist(), fref.tolist()
    for k in range(n):
        if k == jam_k:
            rig.engage_lock(x)
        y_true = x[0]
        y_meas = y_true + noise_y[k]
        if q > 0:
            y_meas = q * round(y_meas / q)
        w_meas = x[4] + noise_w[k]
        f_true = rig.load_force_n(x)
        f_meas = f_true + noise_f[k]
        torque, valve = ctl.step(ref_l[k], y_meas, w_meas, fref_l[k], f_meas)
        out[:, k] = (t[k], ref_l[k], y_meas, w_meas, torque, f_meas, y_true, f_true,
                     x[2] + noise_p[0, k], x[3] + noise_p[1, k], x[5], valve / p.rig.valve_max_v,
                     x[7] + noise_p[2, k], x[8] + noise_p[3, k], float(rig.locked))
        x = rig.step(x, torque, valve)
    result = dict(zip(SIGNALS, out))
    result["locked"] = result["locked"].astype(bool)
    return result
