"""Operating characteristic of every method on the randomized bench: detection delay against
false-alarm rate across thresholds, beside the physical floor, and the CUSUM's stated
false-alarm rate against the rate observed on held-out free runs.

Runs are simulated once (``simulate_runs``: the detector's four inputs of each run, cached as
``.npz`` with its scenario's facts) and every method is evaluated on the cache, at every
threshold at once: a method's thresholds scaled by c raise the flag at the first sample whose
margin (``pipeline.jam_margin``'s per-sample ratio) reaches c, so the first crossing of the
running maximum of the margin gives the delay at every c, and a free run's largest margin
says below which c it would have raised a false alarm.
"""
from __future__ import annotations

import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import norm

from ..bench.params import BenchParams
from ..bench.scenarios import random_scenario
from ..bench.simulate import simulate
from ..core.params import DetectorParams
from ..core.pipeline import LATCH_INPUTS, Detector
from ..io.progress import bar
from .evaluation import DEMAND_HORIZON_S, first_demand
from .false_alarms import excursion_maxima

INPUTS = ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")
# the demand comes within evaluation.DEMAND_HORIZON_S of the lock; delays beyond 1 s after it are misses here
JAMMED_AFTER_LOCK_S = DEMAND_HORIZON_S + 1.0


def lock_kind(rig) -> str:
    """rigid, compliant or friction (``bench.params.RigParams``)."""
    return "friction" if rig.lock_breakaway_n > 0 else "compliant" if rig.lock_stiffness_n_per_m > 0 else "rigid"


def floor_delay(t: np.ndarray, reference: np.ndarray, bench: BenchParams, jam_s: float, z: float) -> float | None:
    """The earliest stamp after the lock at which any detector could tell the locked rod from a free one.

    Until then the free rod's expected position has not left the locked one's by z position-noise
    standard deviations, so the measured positions -- and the controller's torque and speed,
    which follow from them and the reference -- are alike under both: no evidence, kinematic or
    force, exists yet. The free rod's expected motion is the position loop's: velocity
    feed-forward ff of the reference plus a first-order lag at lambda = K_p D_p / A_p (the P loop
    through the drive's speed loop, taken as ideal). Position noise: quantization q / sqrt(12)
    and the sensor's noise, combined. A lock that gives moves the rod too, so this floor, taken
    for a rigid lock, bounds every kind from below.

    Returns
    -------
    float or None
        The stamp [s], None if the separation never reaches it in the run.
    """
    c, e, s = bench.controller, bench.plant, bench.sensors
    lam = c.position_gain_rad_per_s_per_m * e.pump_displacement_m3_per_rad / e.piston_area_m2
    dt = float(t[1] - t[0])
    k0 = int(np.searchsorted(t, jam_s))
    r = reference[k0:]
    y = np.empty_like(r)
    y[0] = r[0]
    a = math.exp(-lam * dt)
    for k in range(1, len(r)):    # y' = ff r' + lam (r - y): the feed-forward step, then the lag's decay
        fed = y[k - 1] + c.feedforward * (r[k] - r[k - 1])
        y[k] = r[k] + a * (fed - r[k])
    sigma = math.sqrt(s.position_resolution_m ** 2 / 12.0 + s.position_noise_m ** 2)
    apart = np.flatnonzero(np.abs(y - y[0]) >= z * sigma)
    return float(t[k0 + apart[0]]) if apart.size else None


def separation_z(target_hours: float, sample_time_s: float) -> float:
    """The one-sided Gaussian quantile whose per-sample tail is one false alarm in ``target_hours``."""
    return float(norm.isf(sample_time_s / (target_hours * 3600.0)))


def _simulate_one(job) -> str:
    seed, jammed, out_dir, z, end_s = job
    path = Path(out_dir) / f"{'jammed' if jammed else 'free'}-{seed}.npz"
    if path.exists():
        return str(path)
    scenario, bench = random_scenario(seed, jammed)
    # cut: a jammed run past the demand horizon and the slowest delay of interest; a free run
    # as long as asked (false alarms are counted per hour)
    scenario = replace(scenario, end_s=min(scenario.end_s, scenario.jam_s + JAMMED_AFTER_LOCK_S if jammed else end_s))
    sig = simulate(scenario, bench)
    t = sig["t"]
    facts = dict(seed=seed, jammed=jammed, reference=scenario.reference, amplitude_m=scenario.amplitude_m,
                 frequency_hz=scenario.frequency_hz, load_n=scenario.load_n, load_sine_n=scenario.load_sine_n,
                 load_sine_hz=scenario.load_sine_hz, jam_s=scenario.jam_s, kind=lock_kind(bench.rig) if jammed else "free",
                 lock_stiffness_n_per_m=bench.rig.lock_stiffness_n_per_m, lock_breakaway_n=bench.rig.lock_breakaway_n,
                 position_resolution_m=bench.sensors.position_resolution_m, start_s=float(t[0]))
    if jammed:
        facts["demand_s"] = first_demand(t, sig["reference_m"], scenario.jam_s)
        facts["floor_s"] = floor_delay(t, sig["reference_m"], bench, scenario.jam_s, z)
    np.savez(path, **{k: sig[k] for k in INPUTS}, facts=json.dumps(facts))
    return str(path)


def simulate_runs(seeds, jammed: bool, out_dir: Path, target_hours: float, free_end_s: float = 28.0,
                  workers: int = 2) -> list[Path]:
    """Simulate the seeded random runs not yet in ``out_dir``; return every run's cache file.

    Free runs end at ``free_end_s`` (``random_scenario``'s 28 s at most), jammed runs
    ``JAMMED_AFTER_LOCK_S`` after their lock."""
    out_dir.mkdir(parents=True, exist_ok=True)
    z = separation_z(target_hours, DetectorParams().detection.sample_time_s)
    jobs = [(s, jammed, str(out_dir), z, free_end_s) for s in seeds]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return [Path(p) for p in bar(pool.map(_simulate_one, jobs, chunksize=2), total=len(jobs),
                                     desc="simulate " + ("jammed" if jammed else "free"), unit="run")]


def load_run(path: Path) -> tuple[dict, list[np.ndarray]]:
    with np.load(path) as z:
        return json.loads(str(z["facts"])), [z[k] for k in INPUTS]


def margins(out: dict, det_params: DetectorParams) -> np.ndarray:
    """Per-sample margin the latch would compare with 1 (``pipeline.jam_margin`` before its max):
    -inf where not armed or nan."""
    first, first_tau, second, second_tau = LATCH_INPUTS[det_params.detection.method]
    d = det_params.detection
    with np.errstate(invalid="ignore"):
        ratio = np.minimum(out[first] / getattr(d, first_tau), out[second] / getattr(d, second_tau))
    return np.where(out["armed"] & ~np.isnan(ratio), ratio, -np.inf)


def _evaluate_one(job) -> dict:
    """Every method on one cached run: what the operating characteristic needs of it."""
    path, methods, scales = job
    facts, cols = load_run(Path(path))
    t = facts["start_s"] + 1e-3 * np.arange(len(cols[0]))
    result = dict(facts=facts, hours=(len(t) * 1e-3) / 3600.0, methods={})
    for name, det_params in methods.items():
        out = Detector(det_params).run(*cols, fast=True)
        m = margins(out, det_params)
        r = dict(max_margin=float(m.max()))
        if facts["jammed"]:
            lock = int(np.searchsorted(t, facts["jam_s"]))
            r["max_margin_before_lock"] = float(m[:lock].max(initial=-np.inf))
            run_max = np.maximum.accumulate(m[lock:])
            first = np.searchsorted(run_max, scales)          # first sample with the running max >= c
            r["flag_s"] = [float(t[lock + k]) if k < len(run_max) else None for k in first.tolist()]
        elif det_params.detection.method == "cusum":
            r["excursions_n_s"] = excursion_maxima(out["cusum_n_s"][out["armed"]]).tolist()
        result["methods"][name] = r
    return result


def evaluate_cache(paths: list[Path], methods: dict[str, DetectorParams], scales: np.ndarray,
                   workers: int = 2) -> list[dict]:
    jobs = [(str(p), methods, scales) for p in paths]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(bar(pool.map(_evaluate_one, jobs, chunksize=4), total=len(jobs), desc="evaluate", unit="run"))


def with_method(det_params: DetectorParams, method: str) -> DetectorParams:
    return replace(det_params, detection=replace(det_params.detection, method=method))
