"""Monte-Carlo verification of a detection method on the randomized bench.

N jammed and N free seeded runs (``scenarios.random_scenario``: references, loads up to
+-14 kN with sinusoids, plant spread). A jam is *detectable* when the reference, in the
second after the lock engages, moves by at least ``DETECTABLE_DEMAND_M`` from its value at
the lock: with no new demand a locked rod looks exactly like a held one, to any method
(a 'hold' reference is never detectable). Runs are independent and reproducible from their seed.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from ..core.params import DetectorParams
from ..core.pipeline import jam_margin
from ..engine import Engine
from ..io.progress import bar
from ..bench.params import BenchParams
from ..bench.scenarios import random_scenario
from ..bench.simulate import lockstep_batches, simulate_many
from .false_alarms import CUSUMS, calibrated, excursion_maxima
from .table import detect

# 10x the encoder resolution (Section 4.2: 5 um): demand any position sensor can resolve
DETECTABLE_DEMAND_M = 50e-6
DEMAND_HORIZON_S = 1.0
# what a run's evaluation reads of its simulation (table.detect's inputs and the stamps)
SIMULATED = ("t", "torque_n_m", "position_m", "speed_rad_per_s", "reference_m", "pressure_a_pa", "pressure_b_pa")


@dataclass
class RunResult:
    seed: int
    jammed: bool
    detectable: bool
    reference: str
    amplitude_mm: float
    frequency_hz: float
    load_kn: float
    load_sine_kn: float
    lock_stiffness_n_per_m: float  # 0: rigid lock
    jam_s: float | None
    demand_s: float | None        # first stamp after the lock with the reference DETECTABLE_DEMAND_M away
    flag_s: float | None          # stamp of the first jam flag, None if never
    delay_s: float | None         # flag - lock, for jammed runs
    demand_delay_s: float | None  # flag - demand: the part of the delay a detector can act on
    margin: float                 # pipeline.jam_margin: >= 1 where the flag rose
    max_variance: float
    max_error_mm: float
    max_flow_mm_s: float
    duration_s: float

    @property
    def false_alarm(self) -> bool:
        return self.flag_s is not None and (not self.jammed or self.flag_s < self.jam_s)


def first_demand(t: np.ndarray, reference_m: np.ndarray, jam_s: float) -> float | None:
    """The first stamp within ``DEMAND_HORIZON_S`` after the lock with the reference
    ``DETECTABLE_DEMAND_M`` from its value at the lock; None: the jam is not detectable.
    """
    after = np.flatnonzero((t >= jam_s) & (t <= jam_s + DEMAND_HORIZON_S))
    moved = np.abs(reference_m[after] - reference_m[after[0]]) >= DETECTABLE_DEMAND_M
    return float(t[after[np.argmax(moved)]]) if moved.any() else None


def run_batch(job) -> list[dict[str, RunResult]]:
    """Simulate a batch of seeded scenarios once, in lockstep; evaluate every method on each."""
    pairs, methods, bench_params, stress = job
    runs = [random_scenario(seed, jammed, bench_params, stress) for seed, jammed in pairs]
    return [_evaluate_run(seed, jammed, scenario, plant, sig, methods)
            for (seed, jammed), (scenario, plant), sig in zip(pairs, runs, simulate_many(runs, signals=SIMULATED))]


def _evaluate_run(seed: int, jammed: bool, scenario, plant, sig: dict, methods: dict) -> dict[str, RunResult]:
    t = sig["t"]
    demand = first_demand(t, sig["reference_m"], scenario.jam_s) if jammed else None
    results = {}
    for name, det_params in methods.items():
        out = detect(sig, det_params)
        k = out["jam_index"]
        flag = float(t[k]) if k >= 0 else None
        armed = out["armed"]
        results[name] = RunResult(
            seed=seed, jammed=jammed, detectable=demand is not None, reference=scenario.reference,
            amplitude_mm=round(scenario.amplitude_m * 1e3, 4), frequency_hz=round(scenario.frequency_hz, 4),
            load_kn=round(scenario.load_n / 1e3, 4), load_sine_kn=round(scenario.load_sine_n / 1e3, 4),
            lock_stiffness_n_per_m=plant.rig.lock_stiffness_n_per_m,
            jam_s=scenario.jam_s, demand_s=demand, flag_s=flag,
            delay_s=None if (flag is None or not jammed) else flag - scenario.jam_s,
            demand_delay_s=None if (flag is None or demand is None) else flag - demand,
            margin=jam_margin(out, det_params.detection),
            max_variance=float(np.nanmax(out["variance_n2_per_s2"][armed])),
            max_error_mm=float(np.max(out["error_mean_m"][armed]) * 1e3),
            max_flow_mm_s=float(np.max(out["flow_rms_m_per_s"][armed]) * 1e3),
            duration_s=float(t[-1] - t[0]))
    return results


def evaluate(runs: int, seed: int, methods: dict[str, DetectorParams], bench_params: BenchParams | None = None,
             engine: Engine | None = None, stress: str | None = None) -> dict[str, list[RunResult]]:
    """``runs`` jammed and ``runs`` free scenarios from seeds ``seed .. seed + runs - 1``, each
    simulated once and evaluated with every method of ``methods`` (name -> parameters), on
    ``engine`` (default: local processes, one per core); ``stress``: on that rig of
    ``scenarios.STRESS_RIGS``.
    """
    bench_params = bench_params or BenchParams()
    engine = engine or Engine()
    pairs = [(seed + i, jammed) for i in range(runs) for jammed in (False, True)]
    results: dict[str, list[RunResult]] = {name: [] for name in methods}
    # every run lasts random_scenario's 11 s: batches in seed order lose nothing to lockstep
    jobs = [(part, methods, bench_params, stress) for part in lockstep_batches(pairs, engine.workers)]
    with engine as pool, bar(total=len(pairs), desc="evaluate", unit="run") as progress:
        for batch in pool.map(run_batch, jobs):
            progress.update(len(batch))
            for per_method in batch:
                for name, r in per_method.items():
                    results[name].append(r)
    return results


# what the calibration reads of a nominal run's detector output (table.calibrate), on armed samples
CALIBRATION_FIELDS = ("variance_n2_per_s2", "error_mean_m", "stall_push_n", "stall_travel_m")


def nominal_batch(job) -> list[tuple[dict, dict, int]]:
    """Free runs of a batch of seeds, replayed as ``eha-fdd calibrate`` replays nominal recordings
    (method thesis): per run its armed indicators (``CALIBRATION_FIELDS``, all armed), each CUSUM's
    excursion maxima by threshold name, and its armed samples.
    """
    seeds, det_params, bench_params, stress = job
    thesis = replace(det_params, detection=replace(det_params.detection, method="thesis"))
    runs = [random_scenario(s, False, bench_params, stress) for s in seeds]
    out = []
    for sig in simulate_many(runs, signals=SIMULATED):
        o = detect(sig, thesis)
        armed = o["armed"]
        kept = {k: o[k][armed] for k in CALIBRATION_FIELDS}
        kept["armed"] = np.ones(int(armed.sum()), dtype=bool)
        out.append((kept, {tau: excursion_maxima(o[f]) for f, tau in CUSUMS}, int(armed.sum())))
    return out


def calibrate_on_bench(det_params: DetectorParams, runs: int, seed: int, bench_params: BenchParams | None = None,
                       engine: Engine | None = None, stress: str | None = None,
                       target_hours: float = 1000.0) -> tuple[DetectorParams, str]:
    """Every threshold chosen as ``eha-fdd calibrate`` chooses it, from ``runs`` free bench runs
    (seeds ``seed ..``) instead of recordings: how a rig's own nominal runs set them.
    """
    bench_params = bench_params or BenchParams()
    engine = engine or Engine()
    seeds = list(range(seed, seed + runs))
    rows = []
    jobs = [(part, det_params, bench_params, stress) for part in lockstep_batches(seeds, engine.workers)]
    with engine as pool, bar(total=runs, desc="calibrate", unit="run") as progress:
        for batch in pool.map(nominal_batch, jobs):
            progress.update(len(batch))
            rows += batch
    hours = sum(n for _, _, n in rows) * det_params.detection.sample_time_s / 3600.0
    excursions = {tau: np.concatenate([m[tau] for _, m, _ in rows]) for _, tau in CUSUMS}
    return calibrated(det_params, [o for o, _, _ in rows], excursions, hours, target_hours=target_hours)


def summarise(results: list[RunResult]) -> dict:
    free = [r for r in results if not r.jammed]
    jammed = [r for r in results if r.jammed]
    detectable = [r for r in jammed if r.detectable]
    hit = [r for r in detectable if r.flag_s is not None and not r.false_alarm]
    delays = np.array([r.delay_s for r in hit]) if hit else np.zeros(0)
    fa_free = [r for r in free if r.false_alarm]
    fa_early = [r for r in jammed if r.false_alarm]
    hours = sum(r.duration_s for r in free) / 3600 + sum((r.jam_s - 17.0) for r in jammed) / 3600
    n_fa = len(fa_free) + len(fa_early)

    demand_delays = np.array([r.demand_delay_s for r in hit]) if hit else np.zeros(0)

    def pct(x, q):
        return float(np.percentile(x, q)) if x.size else math.nan

    return dict(
        free_runs=len(free), jammed_runs=len(jammed), detectable_jams=len(detectable),
        detection_rate=len(hit) / len(detectable) if detectable else math.nan,
        missed=[r.seed for r in detectable if r not in hit],
        false_alarms=n_fa, false_alarm_rate_per_run=n_fa / max(len(free), 1),
        # one-sided 95 % Poisson bound on the count (3.0 for none: the rule of three), per free run
        false_alarm_rate_95_upper=float(chi2.ppf(0.95, 2 * (n_fa + 1)) / 2) / max(len(free), 1),
        max_free_margin=max((r.margin for r in free), default=math.nan),
        nominal_hours=hours, false_alarms_per_hour=n_fa / hours if hours else math.nan,
        false_alarm_seeds=[(r.seed, r.jammed) for r in fa_free + fa_early],
        delay_p50_s=pct(delays, 50), delay_p95_s=pct(delays, 95), delay_max_s=pct(delays, 100),
        demand_delay_p50_s=pct(demand_delays, 50), demand_delay_p95_s=pct(demand_delays, 95),
        demand_delay_max_s=pct(demand_delays, 100))


COMPARED = ("detection_rate", "false_alarms", "false_alarm_rate_95_upper", "false_alarms_per_hour",
            "max_free_margin", "delay_p50_s", "delay_p95_s", "delay_max_s", "demand_delay_p95_s",
            "demand_delay_max_s")


def comparison_markdown(summaries: dict[str, dict]) -> str:
    """One Markdown row per method (``summarise`` outputs) with the figures that compare them."""
    rows = ["| method | detectable jams | " + " | ".join(COMPARED) + " |", "|---|---|" + "---|" * len(COMPARED)]
    for m, s in summaries.items():
        rows.append(f"| {m} | {s['detectable_jams']} | " + " | ".join(
            f"{s[k]:.4g}" if isinstance(s[k], float) else str(s[k]) for k in COMPARED) + " |")
    return "\n".join(rows) + "\n"


def failure_features(results: list[RunResult]) -> list[str]:
    """One line per failure: what kind of scenario it was."""
    lines = []
    for r in results:
        kind = ("FALSE ALARM" if r.false_alarm else
                "MISSED" if r.jammed and r.detectable and r.flag_s is None else
                "SLOW" if r.delay_s is not None and r.delay_s > 0.5 else None)
        if kind:
            lines.append(f"{kind}: seed {r.seed} {'jammed' if r.jammed else 'free'} {r.reference} "
                         f"{r.amplitude_mm:.2f} mm {r.frequency_hz:.2f} Hz, load {r.load_kn:+.1f} kN "
                         f"+ {r.load_sine_kn:.1f} kN sine, lock "
                         + (f"{r.lock_stiffness_n_per_m:.2g} N/m" if r.lock_stiffness_n_per_m else "rigid")
                         + (f", delay {r.delay_s:.3f} s" if r.delay_s is not None else "")
                         + (f" ({r.demand_delay_s:.3f} s after the demand)" if r.demand_delay_s is not None else ""))
    return lines


def write_report(results: list[RunResult], out_dir: Path, title: str) -> dict:
    """JSON (every run + summary), Markdown summary and plots in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(results)
    (out_dir / "runs.json").write_text(json.dumps(dict(summary=summary, runs=[asdict(r) for r in results]),
                                                  indent=1) + "\n")
    lines = [f"# {title}", "", "| figure | value |", "|---|---|"]
    for key in ("free_runs", "jammed_runs", "detectable_jams", "detection_rate", "false_alarms",
                "false_alarm_rate_per_run", "false_alarm_rate_95_upper", "false_alarms_per_hour",
                "max_free_margin", "delay_p50_s", "delay_p95_s", "delay_max_s", "demand_delay_p50_s",
                "demand_delay_p95_s", "demand_delay_max_s"):
        v = summary[key]
        lines.append(f"| {key} | {v:.4g} |" if isinstance(v, float) else f"| {key} | {v} |")
    lines += ["", "## Failures", ""] + (failure_features(results) or ["none"])
    (out_dir / "summary.md").write_text("\n".join(lines) + "\n")
    _plots(results, out_dir)
    return summary


def _plots(results: list[RunResult], out_dir: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    delays = [r.delay_s for r in results if r.delay_s is not None and not r.false_alarm]
    ax[0].hist(delays, bins=30, color="tab:red")
    ax[0].set_title("detection delay after the lock [s]")
    for r_set, colour, label in (([r for r in results if not r.jammed], "tab:blue", "free"),
                                 ([r for r in results if r.jammed and r.detectable], "tab:red", "jammed")):
        ax[1].scatter([r.max_variance for r in r_set], [r.max_error_mm for r in r_set], s=8, c=colour, label=label)
    ax[1].set_xscale("log")
    ax[1].set_yscale("log")
    ax[1].set_xlabel("max variance of disturbance rate [(N/s)^2]")
    ax[1].set_ylabel("max moving average |e| [mm]")
    ax[1].legend()
    ax[1].set_title("indicators: free vs jammed runs")
    free_v = np.sort([max(r.max_variance, 1e-9) for r in results if not r.jammed])
    jam_v = np.sort([max(r.max_variance, 1e-9) for r in results if r.jammed and r.detectable])
    if free_v.size and jam_v.size:
        taus = np.logspace(np.log10(min(free_v[0], jam_v[0])), np.log10(max(free_v[-1], jam_v[-1])), 200)
        fpr = [(free_v >= x).mean() for x in taus]
        tpr = [(jam_v >= x).mean() for x in taus]
        ax[2].plot(fpr, tpr)
    ax[2].set_xlabel("free runs over threshold")
    ax[2].set_ylabel("jammed runs over threshold")
    ax[2].set_title("ROC of the variance indicator alone")
    fig.tight_layout()
    fig.savefig(out_dir / "evaluation.png", dpi=80)
    plt.close(fig)
