"""Run a scenario on the rig at the fixed 1 ms step: controllers, plant, sensors."""
from __future__ import annotations

import numpy as np

from .. import contract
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
           "locked", "true_velocity_m_per_s")
# the measured signals on the contract's topics: what a recording or the bench node carries
REQUIRED_SIGNALS = dict(zip(contract.INPUTS, ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")))
OPTIONAL_SIGNALS = {**dict(zip(contract.PRESSURES, ("pressure_a_pa", "pressure_b_pa"))),
                    **dict(zip(contract.LOAD_SIM, ("valve_command", "load_sim_position_m", "load_sim_pressure_a_pa",
                                                   "load_sim_pressure_b_pa")))}


_BLOCK = 1000  # samples of reference and noise computed at a time


class BenchRun:
    """The rig running a scenario one 1 ms sample at a time: what ``simulate`` loops over and
    what the live bench node ticks. Deterministic for a given scenario seed.

    The plant starts at rest at the scenario's position; the torque command sampled
    at k is the controller's output from the measurements at k, held over [k, k+1).
    """

    def __init__(self, scenario: Scenario, params: BenchParams | None = None, sample_time_s: float = 0.001):
        self.p = p = params or BenchParams()
        self.T = sample_time_s
        self.rig = Rig(p, sample_time_s)
        self.ctl = RigController(p, sample_time_s)
        self.rng = np.random.default_rng(scenario.seed)
        s = p.sensors
        self._noise_std = np.array([s.position_noise_m, s.speed_noise_rad_per_s, s.force_noise_n]
                                   + [s.pressure_noise_pa] * 4)[:, None]
        self.x = self.rig.equilibrium(scenario.position_m)
        self.ctl.preload(p.plant.pump_displacement_m3_per_rad * (self.x[2] - self.x[3])
                         + p.plant.motor_friction_n_m_s_per_rad * self.x[4])
        self.k = 0
        self._block = -1
        self.set_scenario(scenario)

    def set_scenario(self, scenario: Scenario) -> None:
        """Change reference, load or jam time from the next sample on (the state carries over)."""
        self.scenario = scenario
        self._ref_block = -1

    def time_s(self, k: int | None = None) -> float:
        return self.scenario.start_s + self.T * (self.k if k is None else k)

    def _refill(self, block: int) -> None:
        if block != self._block:  # noise: one draw per block, whatever the scenario does
            self._noise = (self.rng.normal(0.0, 1.0, (7, _BLOCK)) * self._noise_std).T.tolist()
            self._block = block
        t = self.scenario.start_s + self.T * (block * _BLOCK + np.arange(_BLOCK))
        self._ref = self.scenario.reference_m(t).tolist()
        self._fref = self.scenario.load_reference_n(t).tolist()
        self._ref_block = block

    def step(self) -> tuple:
        """Advance one sample; return the measured/true signals of ``SIGNALS`` at its instant."""
        k, x, rig, p = self.k, self.x, self.rig, self.p
        block, i = divmod(k, _BLOCK)
        if block != self._ref_block:
            self._refill(block)
        t = self.time_s(k)
        jam_s = self.scenario.jam_s
        if jam_s is not None and not rig.locked and t >= jam_s - 0.5 * self.T:
            rig.engage_lock(x)
        n_y, n_w, n_f, n_pa, n_pb, n_la, n_lb = self._noise[i]
        ref, fref = self._ref[i], self._fref[i]
        q = p.sensors.position_resolution_m
        y_meas = x[0] + n_y
        if q > 0:
            y_meas = q * round(y_meas / q)
        w_meas = x[4] + n_w
        f_true = rig.load_force_n(x)
        f_meas = f_true + n_f
        torque, valve = self.ctl.step(ref, y_meas, w_meas, fref, f_meas)
        row = (t, ref, y_meas, w_meas, torque, f_meas, x[0], f_true, x[2] + n_pa, x[3] + n_pb, x[5],
               valve / p.rig.valve_max_v, x[7] + n_la, x[8] + n_lb, float(rig.locked), x[1])
        self.x = rig.step(x, torque, valve)
        self.k = k + 1
        return row


def simulate(scenario: Scenario, params: BenchParams | None = None,
             sample_time_s: float = 0.001) -> dict[str, np.ndarray]:
    """Simulate ``scenario`` from ``start_s`` to ``end_s``; return the signals of ``SIGNALS``
    (SI; measured unless 'true_'), stamps from ``scenario.start_s`` in steps of ``sample_time_s``.
    """
    run = BenchRun(scenario, params, sample_time_s)
    n = int(round((scenario.end_s - scenario.start_s) / sample_time_s))
    rows = [run.step() for _ in range(n)]
    out = np.array(rows, dtype=float).reshape(n, len(SIGNALS)).T
    result = dict(zip(SIGNALS, out))
    result["locked"] = result["locked"].astype(bool)
    return result
