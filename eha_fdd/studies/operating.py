"""Operating characteristic of every method on the randomized bench: detection delay against
false-alarm rate across thresholds, beside the physical floor, and the CUSUM's stated
false-alarm rate against the rate observed on held-out free runs (its CUSUMs' thresholds
scaled together).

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
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import norm

from ..bench.params import BenchParams
from ..bench.scenarios import random_scenario
from ..bench.simulate import lockstep_batches, simulate_many
from ..engine import process_pool
from ..core.params import DetectorParams
from ..core.pipeline import Detector, latch_ratio
from ..io.progress import bar
from .evaluation import DEMAND_HORIZON_S, first_demand
from .false_alarms import (CHECK_RANKS, CUSUMS, UNDERSTATES, TailFit, bootstrap_rates, excursion_maxima, fit_cusums,
                           observed_rate_per_hour, share_hours, threshold_units)

# the cache's two sets of runs (eha-fdd tail-study reads the first)
CALIBRATION, HELD_OUT = "calibration", "held-out"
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


def cache_path(out_dir: Path, seed: int, jammed: bool) -> Path:
    """Where a run of ``seed`` is cached in ``out_dir`` (the cache's ``CALIBRATION`` or ``HELD_OUT``)."""
    return Path(out_dir) / f"{'jammed' if jammed else 'free'}-{seed}.npz"


def _scenario(seed: int, jammed: bool, end_s: float):
    """The cached run of ``seed``: a jammed run cut past the demand horizon and the slowest delay of
    interest, a free run as long as asked (false alarms are counted per hour).
    """
    scenario, bench = random_scenario(seed, jammed)
    end_s = min(scenario.end_s, scenario.jam_s + JAMMED_AFTER_LOCK_S if jammed else end_s)
    return replace(scenario, end_s=end_s), bench


def _simulate_batch(job) -> list[str]:
    """Simulate a batch of seeds in lockstep (``simulate_many``) and cache each run."""
    seeds, jammed, out_dir, z, end_s = job
    runs = [_scenario(seed, jammed, end_s) for seed in seeds]
    paths = []
    for seed, (scenario, bench), sig in zip(seeds, runs, simulate_many(runs, signals=("t",) + INPUTS)):
        t = sig["t"]
        facts = dict(seed=seed, jammed=jammed, reference=scenario.reference, amplitude_m=scenario.amplitude_m,
                     frequency_hz=scenario.frequency_hz, load_n=scenario.load_n, load_sine_n=scenario.load_sine_n,
                     load_sine_hz=scenario.load_sine_hz, jam_s=scenario.jam_s,
                     kind=lock_kind(bench.rig) if jammed else "free",
                     lock_stiffness_n_per_m=bench.rig.lock_stiffness_n_per_m,
                     lock_breakaway_n=bench.rig.lock_breakaway_n,
                     position_resolution_m=bench.sensors.position_resolution_m, start_s=float(t[0]))
        if jammed:
            facts["demand_s"] = first_demand(t, sig["reference_m"], scenario.jam_s)
            facts["floor_s"] = floor_delay(t, sig["reference_m"], bench, scenario.jam_s, z)
        path = cache_path(out_dir, seed, jammed)
        partial = path.with_name(path.stem + ".partial.npz")   # a run cut off mid-write is never taken as cached
        np.savez(partial, **{k: sig[k] for k in INPUTS}, facts=json.dumps(facts))
        partial.replace(path)
        paths.append(str(path))
    return paths


def simulate_runs(seeds, jammed: bool, out_dir: Path, target_hours: float, free_end_s: float = 28.0,
                  workers: int = 2) -> list[Path]:
    """Simulate the seeded random runs not yet in ``out_dir``; return every run's cache file.

    Free runs end at ``free_end_s`` (``random_scenario``'s 28 s at most), jammed runs
    ``JAMMED_AFTER_LOCK_S`` after their lock. Missing runs are simulated in lockstep batches
    (``bench.simulate.LOCKSTEP_RUNS``, of about one length: sorted by it) over ``workers`` processes.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    z = separation_z(target_hours, DetectorParams().detection.sample_time_s)
    seeds = list(seeds)
    missing = [s for s in seeds if not cache_path(out_dir, s, jammed).exists()]
    missing.sort(key=lambda s: _scenario(s, jammed, free_end_s)[0].end_s)
    jobs = [(part, jammed, str(out_dir), z, free_end_s) for part in lockstep_batches(missing, workers)]
    if jobs:
        desc = "simulate " + ("jammed" if jammed else "free")
        with process_pool(workers) as pool, bar(total=len(missing), desc=desc, unit="run") as progress:
            for done in pool.map(_simulate_batch, jobs):
                progress.update(len(done))
    return [cache_path(out_dir, s, jammed) for s in seeds]


def load_run(path: Path) -> tuple[dict, list[np.ndarray]]:
    with np.load(path) as z:
        return json.loads(str(z["facts"])), [z[k] for k in INPUTS]


def margins(out: dict, det_params: DetectorParams) -> np.ndarray:
    """Per-sample margin the latch would compare with 1 (``pipeline.jam_margin`` before its max):
    -inf where not armed or nan.
    """
    ratio = latch_ratio(out, det_params.detection)
    return np.where(out["armed"] & ~np.isnan(ratio), ratio, -np.inf)


def _evaluate_one(job) -> dict:
    """Every method on one cached run: what the operating characteristic needs of it.

    A free run is cut to stamps before ``free_end_s`` whatever the cache holds, so calibration
    and held-out free runs are the same population: the same load ramp, the same seconds of
    motion per hour.
    """
    path, methods, scales, free_end_s = job
    facts, cols = load_run(Path(path))
    t = facts["start_s"] + 1e-3 * np.arange(len(cols[0]))
    if not facts["jammed"]:
        keep = int(np.searchsorted(t, free_end_s))
        t, cols = t[:keep], [c[:keep] for c in cols]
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
            r["excursions_n_s"] = {field: excursion_maxima(out[field][out["armed"]]).tolist() for field, _ in CUSUMS}
            # the hours those excursions come from: the armed samples (as eha-fdd calibrate counts)
            r["excursion_hours"] = float(out["armed"].sum()) * det_params.detection.sample_time_s / 3600.0
        result["methods"][name] = r
    return result


def evaluate_cache(paths: list[Path], methods: dict[str, DetectorParams], scales: np.ndarray, free_end_s: float,
                   workers: int = 2) -> list[dict]:
    jobs = [(str(p), methods, scales, free_end_s) for p in paths]
    with process_pool(workers) as pool:
        return list(bar(pool.map(_evaluate_one, jobs, chunksize=4), total=len(jobs), desc="evaluate", unit="run"))


def with_method(det_params: DetectorParams, method: str) -> DetectorParams:
    return replace(det_params, detection=replace(det_params.detection, method=method))


# thresholds scaled by these factors: the operating characteristic's points (1: as configured)
SCALES = np.unique(np.concatenate([np.geomspace(0.2, 5.0, 57), [1.0]]))
KINDS = ("rigid", "compliant", "friction")


def calibrate_cusum(results: list[dict], target_hours: float) -> dict[str, TailFit]:
    """Method cusum's tail fits from nominal runs' excursions, by threshold name; each CUSUM's
    threshold is its fit's for ``share_hours(target_hours)`` between false alarms.
    """
    hours = sum(r["methods"]["cusum"]["excursion_hours"] for r in results)
    fits, unfit = fit_cusums({tau: np.concatenate([r["methods"]["cusum"]["excursions_n_s"][field] for r in results])
                              for field, tau in CUSUMS}, hours)
    if unfit:       # a stated rate needs every CUSUM's tail: no threshold is kept here
        raise ValueError("calibration runs: " + "; ".join(f"{tau}: {why}" for tau, why in unfit.items()))
    return fits


def free_hours(results: list[dict]) -> float:
    """Nominal operation in ``results``: free runs whole, jammed runs up to their lock [h]."""
    return sum(r["hours"] if not r["facts"]["jammed"] else (r["facts"]["jam_s"] - r["facts"]["start_s"]) / 3600.0
               for r in results)


def summarise(results: list[dict], name: str) -> dict:
    """One method at its configured thresholds (scale 1) and across scales."""
    i1 = int(np.flatnonzero(SCALES == 1.0)[0])
    free = [r for r in results if not r["facts"]["jammed"]]
    jammed = [r for r in results if r["facts"]["jammed"]]
    hours = free_hours(results)
    early = np.array([r["methods"][name]["max_margin_before_lock"] for r in jammed])
    free_max = np.array([r["methods"][name]["max_margin"] for r in free])
    detectable = [r for r in jammed if r["facts"]["demand_s"] is not None]

    def delays(i):
        out = []
        for r in detectable:
            flag = r["methods"][name]["flag_s"][i]
            ok = flag is not None and r["methods"][name]["max_margin_before_lock"] < SCALES[i]
            out.append(flag - r["facts"]["demand_s"] if ok else math.inf)
        return np.array(out)

    d1 = delays(i1)
    hit = np.isfinite(d1)
    by_kind = {k: (int(np.sum(hit[[r["facts"]["kind"] == k for r in detectable]])),
                   sum(r["facts"]["kind"] == k for r in detectable)) for k in KINDS}
    curve = []
    for i, c in enumerate(SCALES):
        d = delays(i)
        alarms = int(np.sum(free_max >= c) + np.sum(early >= c))
        curve.append(dict(scale=float(c), false_alarms=alarms, per_hour=alarms / hours,
                          detected=float(np.mean(np.isfinite(d))), p50=_pct(d, 50), p95=_pct(d, 95), max=_pct(d, 100)))
    return dict(free_runs=len(free), jammed_runs=len(jammed), detectable=len(detectable), hours=hours,
                detection=float(np.mean(hit)), by_kind=by_kind,
                missed=[r["facts"]["seed"] for r, h in zip(detectable, hit) if not h],
                false_alarms=int(np.sum(free_max >= 1.0) + np.sum(early >= 1.0)),
                largest_free_margin=float(max(np.max(free_max, initial=-np.inf), np.max(early, initial=-np.inf))),
                p50=_pct(d1, 50), p95=_pct(d1, 95), max=_pct(d1, 100), delays=d1.tolist(),
                floors=[(r["facts"]["floor_s"] - r["facts"]["demand_s"]) if r["facts"]["floor_s"] is not None
                        else math.inf for r in detectable],
                curve=curve)


def _pct(x: np.ndarray, q: float) -> float:
    """Percentile with misses as +inf (a p95 over runs of which more than 5 % are missed is inf)."""
    return float(np.percentile(x, q, method="higher")) if len(x) else math.nan


# held-out alarms counted at the threshold where the stated rate is checked by counting: with 10
# counted, the rate's Poisson 90 % interval is 0.54-1.7x the count, about the factor-2 target
VERIFY_COUNT = 10


def excursions(results: list[dict], field: str) -> tuple[list[np.ndarray], np.ndarray]:
    """Each free run's excursion maxima of one CUSUM [N*s] and the hours they come from [h]."""
    free = [r["methods"]["cusum"] for r in results if not r["facts"]["jammed"]]
    return [np.array(r["excursions_n_s"][field]) for r in free], np.array([r["excursion_hours"] for r in free])


def cusum_rates(calibration: dict[str, TailFit], calibration_results: list[dict], results: list[dict],
                thresholds: dict[str, float]) -> dict:
    """Stated against observed, with every CUSUM's threshold scaled by the same c: the calibration's
    tails against the held-out excursions, counted where they reach, extrapolated by their own
    tail fits beyond; the stated rate's 5-95 % band over calibration runs drawn with replacement
    (``false_alarms.bootstrap_rates``, the same draws for every CUSUM; nan where a draw has too few
    excursions of one to fit its tail); and the check by
    counting, at the scale the held-out runs reach ``VERIFY_COUNT`` times. A rate at c is the
    sum of the CUSUMs' (alarms two raise at once counted twice: the union bound).
    """
    held, counted, maxima_by_cusum, band_parts = {}, [], {}, []
    for field, tau in CUSUMS:
        by_run, hours_by_run = excursions(results, field)
        maxima, hours = np.concatenate(by_run), float(hours_by_run.sum())
        maxima_by_cusum[tau] = maxima
        counted.append(maxima / thresholds[tau])
        try:
            held[tau] = TailFit.fit(maxima, hours)
        except ValueError:      # too few held-out excursions for a tail: counts only
            pass
    scaled = np.concatenate(counted)
    start = max(fit.start_n_s / thresholds[tau] for tau, fit in calibration.items())   # in every tail
    grid = np.linspace(start, max(1.0, float(scaled.max(initial=0.0))) * 1.05, 80)
    scales = np.append(grid, 1.0)

    def total(rate) -> np.ndarray:
        return sum(rate(tau, scales * h) for tau, h in thresholds.items())

    self_check = {}
    for field, tau in CUSUMS:
        cal_by_run, cal_hours = excursions(calibration_results, field)
        band_parts.append(bootstrap_rates(cal_by_run, cal_hours, scales * thresholds[tau]))
        self_check[tau] = calibration[tau].stated_over_counted(np.concatenate(cal_by_run))
    band = np.percentile(sum(band_parts), [5, 95], axis=0)
    stated = total(lambda tau, h: calibration[tau].rate_per_hour(h))
    observed = total(lambda tau, h: observed_rate_per_hour(maxima_by_cusum[tau], hours, h))
    held_fit = total(lambda tau, h: held[tau].rate_per_hour(h)) if len(held) == len(CUSUMS) else scales * math.nan
    checked = float(np.sort(scaled)[-VERIFY_COUNT]) if len(scaled) >= VERIFY_COUNT else math.nan
    return dict(thresholds_n_s=thresholds, calibration={tau: fit.as_dict() for tau, fit in calibration.items()},
                calibration_stated_over_counted=self_check,
                held_out={tau: fit.as_dict() for tau, fit in held.items()},
                stated_per_h=float(stated[-1]), stated_band_per_h=band[:, -1].tolist(),
                observed_extrapolated_per_h=float(held_fit[-1]),
                observed_count=int(np.sum(scaled >= 1.0)), observed_hours=hours,
                counted_check=dict(scale=checked, counted_per_h=VERIFY_COUNT / hours,
                                   stated_per_h=float(sum(calibration[tau].rate_per_hour(checked * h)
                                                          for tau, h in thresholds.items()))),
                grid_scale=grid.tolist(), predicted_per_h=stated[:-1].tolist(),
                predicted_band_per_h=band[:, :-1].tolist(), observed_per_h=observed[:-1].tolist(),
                held_out_fit_per_h=held_fit[:-1].tolist())


def markdown(summaries: dict[str, dict], rates: dict | None, target_hours: float) -> str:
    rows = ["| method | detected (rigid / compliant / friction) | false alarms (free runs, hours) "
            "| delay after the demand p50 / p95 / max [s] | stated / observed false-alarm rate [1/h] |",
            "|---|---|---|---|---|"]
    for name, s in summaries.items():
        kinds = " / ".join(f"{h}/{n}" for h, n in (s["by_kind"][k] for k in KINDS))
        rate = ("none stated" if name != "cusum" or rates is None else
                f"{1 / target_hours:.2g} (5-95 %: {rates['stated_band_per_h'][0]:.1g}-"
                f"{rates['stated_band_per_h'][1]:.1g}) / {rates['observed_extrapolated_per_h']:.2g} (extrapolated; "
                f"{rates['observed_count']} counted in {rates['observed_hours']:.2f} h)")
        rows.append(f"| {name} | {100 * s['detection']:.1f} % ({kinds}) | {s['false_alarms']} "
                    f"({s['free_runs']}, {s['hours']:.2f} h) | {s['p50']:.3f} / {s['p95']:.3f} / {s['max']:.3f} "
                    f"| {rate} |")
    if rates is not None and math.isfinite(rates["counted_check"]["scale"]):
        c = rates["counted_check"]
        units = threshold_units()
        h = ", ".join(f"{tau} {c['scale'] * v:.3g} {units[tau]}" for tau, v in rates["thresholds_n_s"].items())
        rows.append(f"\ncusum checked by counting at {c['scale']:.3g}x its thresholds ({h}; the held-out runs' "
                    f"{VERIFY_COUNT}th largest excursion of any): stated {c['stated_per_h']:.3g}/h, counted "
                    f"{c['counted_per_h']:.3g}/h")
    if rates is not None:
        own = ", ".join(f"{tau} {v:.2f}" for tau, v in rates["calibration_stated_over_counted"].items())
        rows.append(f"\ncalibration tails against their own counts (stated / counted, the smallest at the "
                    f"{'th and '.join(map(str, CHECK_RANKS))}th largest excursion; below {UNDERSTATES:g}: "
                    f"heavier than exponential, the threshold too low): {own}")
    return "\n".join(rows) + "\n"


def plot(summaries: dict[str, dict], rates: dict | None, out_dir: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(18, 5))
    for name, s in summaries.items():
        c = [p for p in s["curve"] if p["per_hour"] > 0 or True]
        x = [max(p["per_hour"], 1e-2) for p in c]
        line, = ax[0].plot(x, [p["p95"] for p in c], "-", label=f"{name} p95")
        ax[0].plot(x, [p["p50"] for p in c], ":", color=line.get_color(), label=f"{name} p50")
        one = next(p for p in c if p["scale"] == 1.0)
        ax[0].plot([max(one["per_hour"], 1e-2)], [one["p95"]], "o", color=line.get_color())
        fl = np.array(s["floors"])
        d = np.array(s["delays"])
        ax[2].scatter(np.clip(fl, -1.0, 1.0), np.clip(d, -0.2, 1.05), s=10, color=line.get_color(), label=name)
    floors = np.array(next(iter(summaries.values()))["floors"])
    for q, ls in ((50, ":"), (95, "-")):
        ax[0].axhline(np.percentile(floors, q), color="k", ls=ls, lw=1, label=f"floor p{q}")
    ax[0].set_xscale("log")
    ax[0].set_ylim(-0.3, 1.05)
    ax[0].set_xlabel("false alarms per hour (held-out free operation; 1e-2: none)")
    ax[0].set_ylabel("delay after the first demand [s] (1: missed)")
    ax[0].set_title("operating characteristic: thresholds x 0.2 .. 5 (dot: configured)")
    ax[0].legend(fontsize=7)
    lim = [-1.0, 1.05]
    ax[2].plot(lim, lim, "k--", lw=1, label="delay = floor")
    ax[2].set_xlabel("floor: the free rod leaves the locked one by z sigma, after the demand [s]")
    ax[2].set_ylabel("method's delay after the demand [s] (1.05: missed)")
    ax[2].set_title("run by run, configured thresholds")
    ax[2].legend(fontsize=7)
    if rates is not None:
        g = np.array(rates["grid_scale"])
        ax[1].semilogy(g, rates["predicted_per_h"], "b-", label="stated: calibration runs' tail fit")
        ax[1].fill_between(g, *rates["predicted_band_per_h"], color="b", alpha=0.15,
                           label="stated, 5-95 % over calibration runs resampled")
        ax[1].semilogy(g, rates["held_out_fit_per_h"], "g--", label="held-out runs' tail fit")
        obs = np.array(rates["observed_per_h"])
        ax[1].semilogy(g[obs > 0], obs[obs > 0], "r.", label="held-out: counted")
        ax[1].axvline(1.0, color="k", ls=":", label="thresholds for the target")
        units = threshold_units()
        ax[1].set_xlabel("every CUSUM threshold x c (1: " + ", ".join(
            f"{v:.3g} {units[tau]}" for tau, v in rates["thresholds_n_s"].items()) + ")")
        ax[1].set_ylabel("false alarms per hour")
        ax[1].set_title("cusum (any CUSUM): stated against observed false-alarm rate")
        ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "operating.png", dpi=90)
    plt.close(fig)


def study(det_params: DetectorParams, cache: Path, out_dir: Path, names: list[str], calibration_seeds,
          free_seeds, jammed_seeds, free_end_s: float, target_hours: float, workers: int = 2) -> str:
    """Simulate what is not cached, calibrate the CUSUM on the calibration runs, evaluate every
    method on the held-out runs; write operating.json and operating.png; return the Markdown table.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    # calibration runs only as long as they are evaluated (a longer cached run is cut alike)
    cal = simulate_runs(calibration_seeds, False, cache / CALIBRATION, target_hours, free_end_s, workers=workers)
    jammed = simulate_runs(jammed_seeds, True, cache / HELD_OUT, target_hours, workers=workers)
    free = simulate_runs(free_seeds, False, cache / HELD_OUT, target_hours, free_end_s, workers=workers)
    methods = {m: with_method(det_params, m) for m in names}
    rates = None
    if "cusum" in methods:
        calibration = evaluate_cache(cal, {"cusum": methods["cusum"]}, SCALES, free_end_s, workers)
        fits = calibrate_cusum(calibration, target_hours)
        thresholds = {tau: fit.threshold(share_hours(target_hours)) for tau, fit in fits.items()}
        methods["cusum"] = replace(methods["cusum"], detection=replace(methods["cusum"].detection, **thresholds))
    results = evaluate_cache(jammed + free, methods, SCALES, free_end_s, workers)
    summaries = {m: summarise(results, m) for m in methods}
    if "cusum" in methods:
        rates = cusum_rates(fits, calibration, results, thresholds)
    (out_dir / "operating.json").write_text(json.dumps(dict(summaries=summaries, cusum_rates=rates,
                                                            target_hours=target_hours), indent=1) + "\n")
    plot(summaries, rates, out_dir)
    return markdown(summaries, rates, target_hours)
