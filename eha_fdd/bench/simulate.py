"""Run a scenario on the rig at the fixed 1 ms step: controllers, plant, sensors."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .. import contract
from ..core.model import load_sim_linearisation
from ..core.params import PlausibilityParams
from ..core.spec import ParameterError
from .params import BenchParams
from .plant import Rig, over_runs, shared_substeps
from .scenarios import Scenario


def _gains(p: BenchParams, sample_time_s: float) -> tuple[float, ...]:
    """One run's controller constants, as RigController.step unpacks them."""
    c = p.controller
    lin = load_sim_linearisation(p.load_sim)
    ff_gain = p.plant.piston_area_m2 / p.plant.pump_displacement_m3_per_rad  # (rad/s) per (m/s)
    return (c.position_gain_rad_per_s_per_m, c.feedforward * ff_gain, c.speed_gain_n_m_s_per_rad,
            c.speed_integral_n_m_per_rad, c.force_gain_v_per_n, c.force_integral_v_per_n_s,
            lin.effective_area_m2 / lin.flow_gain_m3_per_s,   # V per (m/s) of rod motion
            p.plant.torque_limit_n_m, p.rig.valve_max_v)


class RigController:
    """Discrete controllers of the rig, sampled at 1 kHz.

    EHA: speed command = K_p e + feed-forward of the reference velocity (no position
    integral: Section 5.3 cancels it), then the drive's PI speed loop -> torque.
    Load simulator: PI force loop plus feed-forward of the EHA rod velocity.
    ``p`` one BenchParams (floats) or a sequence of them (arrays over runs, as ``plant.Rig``).
    """

    def __init__(self, p: BenchParams | Sequence[BenchParams], sample_time_s: float):
        o, ps = over_runs(p)
        self.o, self.t = o, sample_time_s
        self._gains = tuple(o.column(list(v)) for v in zip(*(_gains(q, sample_time_s) for q in ps)))
        # the rod velocity's 50 Hz first-order filter, per sample (a float: no numpy scalar in the loop)
        self._alpha = float(1.0 - np.exp(-2 * np.pi * 50.0 * sample_time_s))
        self.speed_int = o.each(0.0, len(ps))
        self.force_int = o.each(0.0, len(ps))
        self.prev_ref = None      # the first sample has no reference rate, nor rod velocity
        self.prev_pos = None
        self.rod_velocity = o.each(0.0, len(ps))

    def preload(self, torque_n_m) -> None:
        """Start with the speed integrator holding ``torque_n_m`` (a rig already under control)."""
        self.speed_int = torque_n_m

    def step(self, ref_m, pos_m, speed, force_ref_n, force_n):
        minimum, maximum = self.o.minimum, self.o.maximum
        kp, kff, kw, kwi, kf, kfi, ls_ff, lim, valve_max = self._gains
        t = self.t
        ref_rate = 0.0 if self.prev_ref is None else (ref_m - self.prev_ref) / t
        self.prev_ref = ref_m
        w_ref = kp * (ref_m - pos_m) + kff * ref_rate
        err = w_ref - speed
        self.speed_int = minimum(maximum(self.speed_int + kwi * err * t, -lim), lim)       # anti-windup
        torque = minimum(maximum(kw * err + self.speed_int, -lim), lim)
        # rod velocity for the load simulator's feed-forward: 50 Hz-filtered position difference
        if self.prev_pos is not None:
            raw = (pos_m - self.prev_pos) / t
            self.rod_velocity = self.rod_velocity + self._alpha * (raw - self.rod_velocity)
        self.prev_pos = pos_m
        ferr = force_ref_n - force_n
        self.force_int = minimum(maximum(self.force_int + kfi * ferr * t, -valve_max), valve_max)
        # rod extending: the load simulator must retract (x_v < 0) to keep the spring force
        valve = kf * ferr + self.force_int - ls_ff * self.rod_velocity
        return torque, minimum(maximum(valve, -valve_max), valve_max)


SIGNALS = ("t", "reference_m", "position_m", "speed_rad_per_s", "torque_n_m", "load_force_n",
           "true_position_m", "true_load_force_n", "pressure_a_pa", "pressure_b_pa",
           "load_sim_position_m", "valve_command", "load_sim_pressure_a_pa", "load_sim_pressure_b_pa",
           "locked", "true_velocity_m_per_s")
# the measured signals on the contract's topics: what a recording or the bench node carries
REQUIRED_SIGNALS = dict(zip(contract.INPUTS, ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")))
OPTIONAL_SIGNALS = {**dict(zip(contract.PRESSURES, ("pressure_a_pa", "pressure_b_pa"))),
                    **dict(zip(contract.LOAD_SIM, ("valve_command", "load_sim_position_m", "load_sim_pressure_a_pa",
                                                   "load_sim_pressure_b_pa")))}


_BLOCK = 1000  # samples of reference and noise computed at a time (and how often the stroke is checked)
# a rod beyond this is no rig's (the detector drops such a position as implausible)
STROKE_LIMIT_M = PlausibilityParams().position_limit_m
# Lockstep costs ~2 ms of CPU a sample whatever the runs (numpy's per-call overhead) plus ~5 us a
# run: from about 30 runs on it beats one run at a time on floats (~0.1 ms a sample), ~20x from
# 1000 (benchmarks/sim_speed.py). A batch holds 8 bytes x its runs x their samples x the signals
# kept (11 000 samples of 5 signals: 440 kB a run).
LOCKSTEP_FROM = 32
LOCKSTEP_RUNS = 1024


class BenchRun:
    """The rig running a scenario one 1 ms sample at a time: what ``simulate`` loops over and
    what the live bench node ticks. Deterministic for a given scenario seed.

    The plant starts at rest at the scenario's position; the torque command sampled
    at k is the controller's output from the measurements at k, held over [k, k+1).
    A sequence of scenarios with one of parameters (``simulate_many``): the runs in lockstep,
    sample k of each at once, every value in ``step``'s row an array over the runs.
    """

    def __init__(self, scenario: Scenario | Sequence[Scenario],
                 params: BenchParams | Sequence[BenchParams] | None = None, sample_time_s: float = 0.001):
        self.p = p = params or BenchParams()
        o, ps = over_runs(p)
        self.o = o
        self.T = sample_time_s
        self.rig = Rig(p, sample_time_s)
        self.ctl = RigController(p, sample_time_s)
        self.set_scenario(scenario)
        self.rngs = [np.random.default_rng(s.seed) for s in self.scenarios]
        self._noise_std = np.array([[s.position_noise_m, s.speed_noise_rad_per_s, s.force_noise_n]
                                    + [s.pressure_noise_pa] * 4 for s in (q.sensors for q in ps)])[:, :, None]
        q = o.column([q.sensors.position_resolution_m for q in ps])
        self._quantum = q, o.where(q > 0.0, q, 1.0)     # the step, and what y is divided by (1: none)
        self._valve_max = o.column([q.rig.valve_max_v for q in ps])
        self.x = self.rig.equilibrium(o.column([s.position_m for s in self.scenarios]))
        # the drive: torque = gain x the command through its current loop's first-order lag
        self._drive_exact = all(q.plant.torque_gain == 1.0 and q.plant.torque_lag_s == 0.0 for q in ps)
        self._torque_gain = o.column([q.plant.torque_gain for q in ps])
        self._torque_alpha = o.column([1.0 - math.exp(-sample_time_s / q.plant.torque_lag_s)
                                       if q.plant.torque_lag_s > 0.0 else 1.0 for q in ps])
        self.drive_torque_n_m = (  # what holds the resting rig: the pressure's torque and the motor's friction
            o.column([q.plant.pump_displacement_m3_per_rad for q in ps]) * (self.x[2] - self.x[3])
            + o.column([q.plant.motor_friction_n_m_s_per_rad for q in ps]) * self.x[4])
        self.ctl.preload(self.drive_torque_n_m / self._torque_gain)
        self.k = 0
        self._block = -1

    def set_scenario(self, scenario: Scenario | Sequence[Scenario]) -> None:
        """Change reference, load or jam time from the next sample on (the state carries over)."""
        self.scenario = scenario
        self.scenarios = [scenario] if isinstance(scenario, Scenario) else list(scenario)
        if len(self.scenarios) != self.rig.runs:
            raise ValueError(f"{len(self.scenarios)} scenarios for {self.rig.runs} runs' parameters")
        self._start = self.o.column([s.start_s for s in self.scenarios])
        self._spring = self.o.column([s.load_spring_n_per_m for s in self.scenarios])
        self._spring_from_m = self.o.column([s.position_m for s in self.scenarios])
        self._lock_at = self.o.column([math.inf if s.jam_s is None else s.jam_s - 0.5 * self.T
                                       for s in self.scenarios])
        self._ref_block = -1

    def time_s(self, k: int | None = None):
        return self._start + self.T * (self.k if k is None else k)

    def _check_stroke(self) -> None:
        """Refuse to go on once a rod is beyond the stroke: an unstable rig's loop diverges to
        kilometres and kilobar, which no detector result means anything on.
        """
        y = self.x[0]
        out = ~np.isfinite(y) | (np.abs(y) > STROKE_LIMIT_M)
        if self.o.any(out):
            r = int(np.flatnonzero(np.atleast_1d(out))[0])
            s = self.scenarios[r]
            raise ParameterError(
                f"bench: run '{s.name}' (seed {s.seed}): the rod left the {STROKE_LIMIT_M * 1e3:g} mm stroke "
                f"({float(np.atleast_1d(y)[r]) * 1e3:.4g} mm by stamp {float(np.atleast_1d(self.time_s())[r]):.3f} s): "
                "its rig parameters make the simulated loop unstable")

    def _refill(self, block: int) -> None:
        self._check_stroke()
        samples = self.o.samples
        if block != self._block:  # noise: one draw per block, whatever the scenario does
            self._noise = samples(np.stack([rng.normal(0.0, 1.0, (7, _BLOCK)) for rng in self.rngs])
                                  * self._noise_std)
            self._block = block
        k = block * _BLOCK + np.arange(_BLOCK)
        t = [s.start_s + self.T * k for s in self.scenarios]
        self._ref = samples(np.stack([s.reference_m(ts) for s, ts in zip(self.scenarios, t)]))
        self._fref = samples(np.stack([s.load_reference_n(ts) for s, ts in zip(self.scenarios, t)]))
        self._ref_block = block

    def step(self) -> tuple:
        """Advance one sample; return the measured/true signals of ``SIGNALS`` at its instant."""
        k, x, rig, o = self.k, self.x, self.rig, self.o
        block, i = divmod(k, _BLOCK)
        if block != self._ref_block:
            self._refill(block)
        t = self.time_s(k)
        engage = o.logical_not(rig.locked) & (t >= self._lock_at)
        if o.any(engage):
            rig.engage_lock(x, engage)
        n_y, n_w, n_f, n_pa, n_pb, n_la, n_lb = self._noise[i]
        ref = self._ref[i]
        q, divisor = self._quantum
        y_meas = x[0] + n_y
        y_meas = o.where(q > 0.0, q * o.round(y_meas / divisor), y_meas)
        fref = self._fref[i] + self._spring * (y_meas - self._spring_from_m)
        w_meas = x[4] + n_w
        f_true = rig.load_force_n(x)
        f_meas = f_true + n_f
        torque, valve = self.ctl.step(ref, y_meas, w_meas, fref, f_meas)
        row = (t, ref, y_meas, w_meas, torque, f_meas, x[0], f_true, x[2] + n_pa, x[3] + n_pb, x[5],
               valve / self._valve_max, x[7] + n_la, x[8] + n_lb, rig.locked * 1.0, x[1])
        self.drive_torque_n_m = torque if self._drive_exact else (
            self.drive_torque_n_m + self._torque_alpha * (self._torque_gain * torque - self.drive_torque_n_m))
        self.x = rig.step(x, self.drive_torque_n_m, valve)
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


def simulate_many(runs: Sequence[tuple[Scenario, BenchParams | None]], sample_time_s: float = 0.001,
                  signals: Sequence[str] = SIGNALS, min_lockstep: int = LOCKSTEP_FROM) -> list[dict[str, np.ndarray]]:
    """``simulate`` of every (scenario, parameters) pair of ``runs``, stepped in lockstep:
    what ``simulate`` returns for each, in order, restricted to ``signals`` (names of ``SIGNALS``).

    Runs may differ in every parameter and in start, end and jam time, not in
    ``integration.substeps``. A run that has ended is stepped on with the others until the
    longest ends (its samples past its end are dropped): batch runs of about one length.
    Memory: 8 bytes x runs x the longest run's samples x len(signals). Fewer runs than
    ``min_lockstep`` are simulated one at a time (the same code on floats: cheaper there).
    """
    unknown = [s for s in signals if s not in SIGNALS]
    if unknown:
        raise ValueError(f"simulate_many signals: {', '.join(unknown)} not among {', '.join(SIGNALS)}")
    if not runs:
        return []
    scenarios, params = [s for s, _ in runs], [p or BenchParams() for _, p in runs]
    for s in scenarios:
        if not math.isfinite(s.end_s):
            raise ValueError(f"scenario '{s.name}': end_s {s.end_s} is not finite")
    shared_substeps(params)
    if len(runs) < min_lockstep:
        return [{k: sig[k] for k in signals}
                for sig in (simulate(s, p, sample_time_s) for s, p in zip(scenarios, params))]
    lengths = [int(round((s.end_s - s.start_s) / sample_time_s)) for s in scenarios]
    run = BenchRun(scenarios, params, sample_time_s)
    keep = [SIGNALS.index(s) for s in signals]
    out = np.empty((len(runs), len(keep), max(lengths)))     # run by run, each signal contiguous in time
    for k in range(out.shape[2]):
        row = run.step()
        for j, i in enumerate(keep):
            out[:, j, k] = row[i]
    results = []
    for r, n in enumerate(lengths):
        result = dict(zip(signals, out[r, :, :n]))
        if "locked" in result:
            result["locked"] = result["locked"].astype(bool)
        results.append(result)
    return results


def lockstep_batches(items: Sequence, workers: int, size: int = LOCKSTEP_RUNS) -> list[list]:
    """``items`` (runs, or what makes them) in consecutive batches for ``simulate_many``: at most
    ``size`` each, at least one per worker while there are items, of about equal sizes.
    """
    if not items:
        return []
    n = max(min(workers, len(items)), -(-len(items) // size))
    return [list(items[i[0]:i[-1] + 1]) for i in np.array_split(np.arange(len(items)), n)]
