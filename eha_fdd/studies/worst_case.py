"""Worst-case search for false alarms: the free bench run that comes closest to a jam flag.

Search space: never-jammed runs of the randomized bench with the ranges of ``scenarios``
(reference kind, amplitude, frequency, operating position, constant load, a 0-2 kN load
sine, the rig spread). Objective, per method: ``pipeline.jam_margin`` (>= 1 is a false alarm).

Two stages. A seeded random search over half the budget, with every rig factor at one end
of its spread (extremes are where a detector's assumptions break), each run simulated once
and scored by every method. Then, per method, Nelder-Mead from its best points over all
continuous parameters inside their ranges (reference kind and noise seed kept), one
refinement per process. Everything follows from the seed.

Runs are shortened to stamps 17-25 s: 2 s at rest, the load ramp at 19-19.5 s (the thesis
thresholds' own worst case, README Calibration), motion from 20 s and 5 s of it.
"""
from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..core.params import DetectorParams
from ..core.pipeline import LATCH_INPUTS, jam_margin
from ..engine import Engine
from ..bench.params import BenchParams
from ..bench.scenarios import (LOAD_RANGE_N, LOAD_SINE_RANGE_HZ, LOAD_SINE_RANGE_N, POSITION_RANGE_M, REFERENCE_KINDS,
                               RIG_SPREAD, Scenario, motion_ranges, spread_rig)
from ..bench.simulate import simulate
from .table import detect

END_S = 25.0
STARTS_PER_METHOD = 2        # refinements per method, from its best random points
SIMPLEX_STEP = 0.25          # initial Nelder-Mead step, as a fraction of each range


def bounds(kind: str) -> dict[str, tuple[float, float]]:
    """The continuous parameters of a run with reference ``kind`` and their ranges (SI)."""
    amplitude_m, frequency_hz = motion_ranges(kind)
    motion = {} if kind == "hold" else dict(amplitude_m=amplitude_m, frequency_hz=frequency_hz)
    return dict(**motion, position_m=POSITION_RANGE_M, load_n=LOAD_RANGE_N,
                load_sine_n=(0.0, LOAD_SINE_RANGE_N[1]), load_sine_hz=LOAD_SINE_RANGE_HZ, **RIG_SPREAD)


def run_of(point: dict, base: BenchParams) -> tuple[Scenario, BenchParams]:
    """The free scenario and rig of a search point ({reference, seed, **bounds(reference)})."""
    scenario = Scenario(name=f"worst-case-{point['seed']}", reference=point["reference"],
                        amplitude_m=point.get("amplitude_m", 0.0), frequency_hz=point.get("frequency_hz", 0.0),
                        position_m=point["position_m"], load_n=point["load_n"], load_sine_n=point["load_sine_n"],
                        load_sine_hz=point["load_sine_hz"], end_s=END_S, seed=point["seed"])
    return scenario, spread_rig(base, {name: point[name] for name in RIG_SPREAD})


def margins(point: dict, methods: dict[str, DetectorParams], base: BenchParams) -> dict[str, float]:
    """Simulate ``point`` once; every method's jam margin on it."""
    sig = simulate(*run_of(point, base))
    return {name: jam_margin(detect(sig, p), p.detection) for name, p in methods.items()}


def random_points(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(n):
        kind = str(rng.choice(list(REFERENCE_KINDS)))     # every kind equally: rare ones may be the worst
        point = dict(reference=kind, seed=int(rng.integers(2**31)))
        for name, (lo, hi) in bounds(kind).items():
            point[name] = float(rng.choice((lo, hi)) if name in RIG_SPREAD else rng.uniform(lo, hi))
        points.append(point)
    return points


def _score(job) -> dict:
    point, methods, base = job
    return dict(stage="random", point=point, margins=margins(point, methods, base))


class _BudgetSpent(Exception):
    pass


def _refine(job) -> list[dict]:
    """Nelder-Mead on ``method``'s margin from the random-stage run ``seed_run`` in the unit cube
    of its kind's ranges; at most ``evaluations`` new runs. Returns every one of them.
    """
    from scipy.optimize import minimize

    method, seed_run, evaluations, methods, base = job
    start = seed_run["point"]
    ranges = bounds(start["reference"])
    names = list(ranges)
    lo, hi = np.array(list(ranges.values())).T
    records = []

    def objective(u):
        if np.array_equal(u, u0):   # the start: already simulated
            return -seed_run["margins"][method]
        if len(records) == evaluations:
            raise _BudgetSpent
        point = {**start, **{n: float(v) for n, v in zip(names, lo + (hi - lo) * np.clip(u, 0.0, 1.0))}}
        records.append(dict(stage="refine", refined_for=method, point=point, margins=margins(point, methods, base)))
        return -records[-1]["margins"][method]

    u0 = (np.array([start[n] for n in names]) - lo) / (hi - lo)
    # first steps towards the inside of the ranges: the random stage put the rig at its corners
    simplex = [u0] + [u0 + SIMPLEX_STEP * np.where(np.arange(len(names)) == i, 1.0 if u0[i] < 0.5 else -1.0, 0.0)
                      for i in range(len(names))]
    try:
        minimize(objective, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(names),
                 options=dict(initial_simplex=np.array(simplex), xatol=1e-3, fatol=1e-3))
    except _BudgetSpent:
        pass
    return records


def search(methods: dict[str, DetectorParams], budget: int, seed: int, base: BenchParams | None = None,
           engine: Engine | None = None, log: Callable[[str], None] | None = None) -> list[dict]:
    """At most ``budget`` simulated runs: half random, the rest split over the methods'
    refinements, on ``engine`` (default: local processes, one per core). Returns every evaluated
    run ({stage, point, margins[, refined_for]}) in a seed-determined order.
    """
    base = base or BenchParams()
    n_random = max(1, budget // 2)
    per_method = (budget - n_random) // len(methods)
    starts = min(STARTS_PER_METHOD, per_method)
    with engine or Engine() as pool:
        if log:
            log(f"random stage: {n_random} runs")
        records = list(pool.map(_score, [(p, methods, base) for p in random_points(n_random, seed)]))
        if not starts:
            return records
        jobs = [(m, r, per_method // starts, methods, base) for m in methods
                for r in sorted(records, key=lambda r: -r["margins"][m])[:starts]]
        if log:
            log(f"refinement: {len(jobs)} Nelder-Mead runs of <= {per_method // starts} runs each")
        for refined in pool.map(_refine, jobs):
            records += refined
    return records


def ranked(records: list[dict], method: str) -> list[dict]:
    """Runs from the most dangerous for ``method`` down, each scenario once (two methods'
    refinements from one start may try the same point).
    """
    seen, out = set(), []
    for r in sorted(records, key=lambda r: -r["margins"][method]):
        key = tuple(sorted(r["point"].items()))
        if key not in seen:
            seen.add(key)
            out.append(r)
    return out


# how a parameter is shown: label, unit, scale from SI (the rig factors are shown as they are)
_SHOWN = dict(amplitude_m=("amplitude", "mm", 1e3), frequency_hz=("frequency", "Hz", 1.0),
              position_m=("position", "mm", 1e3), load_n=("load", "kN", 1e-3), abs_load_n=("abs(load)", "kN", 1e-3),
              load_sine_n=("load sine", "kN", 1e-3), load_sine_hz=("load sine", "Hz", 1.0),
              position_resolution_m=("encoder step", "um", 1e6))


def _label(name: str) -> str:
    label, unit, _ = _SHOWN.get(name, (name, "", 1.0))
    return f"{label} [{unit}]" if unit else label


def _shown(name: str, point: dict) -> float:
    return point[name] * _SHOWN.get(name, (None, None, 1.0))[2]


def describe(point: dict) -> str:
    """One line: the scenario in readable units, then the rig spread."""
    names = bounds(point["reference"])
    scenario = [f"{_label(n)} {_shown(n, point):.4g}" for n in names if n not in RIG_SPREAD]
    rig = [f"{n} {_shown(n, point):.3g}" for n in RIG_SPREAD]
    return f"{point['reference']}, " + ", ".join(scenario) + f" (seed {point['seed']}); rig: " + ", ".join(rig)


def worst_markdown(worst: dict[str, dict]) -> str:
    """Method -> its worst record (``write_report``'s return) as a Markdown table."""
    rows = ["| method | worst margin | false alarm | worst scenario |", "|---|---|---|---|"]
    for m, r in worst.items():
        margin = r["margins"][m]
        rows.append(f"| {m} | {margin:.4g} | {'YES' if margin >= 1.0 else 'no'} | {describe(r['point'])} |")
    return "\n".join(rows) + "\n"


def sensitivity(records: list[dict], method: str) -> dict[str, float]:
    """Spearman rank correlation of ``method``'s margin with each parameter over the random stage."""
    from scipy.stats import spearmanr

    sample = [r for r in records if r["stage"] == "random"]
    # every continuous parameter (a sine run has them all), and the load's size: it pushes either way
    columns = {name: (lambda p, name=name: p.get(name)) for name in bounds("sine")}
    columns["abs_load_n"] = lambda p: abs(p["load_n"])
    out = {}
    for name, column in columns.items():
        have = [(column(r["point"]), r["margins"][method]) for r in sample if column(r["point"]) is not None]
        if len(have) >= 3 and len({x for x, _ in have}) > 1:
            out[name] = float(spearmanr(*zip(*have)).statistic)
    return out


def write_report(records: list[dict], methods: dict[str, DetectorParams], out_dir: Path, budget: int,
                 seed: int) -> dict[str, dict]:
    """``worst_case.json`` (every run), ``worst_case.md`` and ``worst_case.png`` in ``out_dir``;
    returns the worst run per method.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    worst = {m: ranked(records, m)[0] for m in methods}
    thresholds = {m: {tau: getattr(p.detection, tau) for _, tau in LATCH_INPUTS[p.detection.method]}
                  for m, p in methods.items()}
    (out_dir / "worst_case.json").write_text(json.dumps(
        dict(budget=budget, seed=seed, run_stamps_s=[17.0, END_S], thresholds=thresholds, worst=worst,
             runs=records), indent=1) + "\n")
    n_random = sum(r["stage"] == "random" for r in records)
    lines = [f"# Worst-case false-alarm search: {len(records)} free runs, seed {seed}", "",
             f"{n_random} random runs (rig spread at its extremes), {len(records) - n_random} in Nelder-Mead "
             f"refinements of each method's best {STARTS_PER_METHOD}; stamps 17-{END_S:g} s (load ramp at 19 s, "
             "motion from 20 s). Margin = max over armed samples of min(first indicator / threshold, "
             "second indicator / threshold); >= 1 is a false alarm.", "",
             "| method | worst margin | false alarms found | worst scenario |", "|---|---|---|---|"]
    for m, r in worst.items():
        distinct = ranked(records, m)
        n_fa = sum(x["margins"][m] >= 1.0 for x in distinct)
        lines.append(f"| {m} | {r['margins'][m]:.3g} | {n_fa} of {len(distinct)} | {describe(r['point'])} |")
    for m in methods:
        top = ranked(records, m)[:5]
        lines += ["", f"## {m}", "", "Most dangerous scenario:", "", "| parameter | value |", "|---|---|",
                  f"| margin | {top[0]['margins'][m]:.4g} |", f"| reference | {top[0]['point']['reference']} |",
                  f"| seed | {top[0]['point']['seed']} |"]
        lines += [f"| {_label(n)} | {_shown(n, top[0]['point']):.4g} |" for n in bounds(top[0]["point"]["reference"])]
        lines += ["", "Top 5:", "", "| # | margin | stage | scenario |", "|---|---|---|---|"]
        lines += [f"| {i + 1} | {r['margins'][m]:.4g} | {r['stage']} | {describe(r['point'])} |"
                  for i, r in enumerate(top)]
        kinds = {}
        for r in records:
            kinds.setdefault(r["point"]["reference"], []).append(r["margins"][m])
        lines += ["", "Margin by reference kind (all runs): " + ", ".join(
            f"{k} max {max(v):.3g} (median {np.median(v):.3g}, {len(v)} runs)" for k, v in sorted(kinds.items()))]
        rho = sensitivity(records, m)
        lines += ["", "Rank correlation of the margin with each parameter (random stage; |rho| large = matters):",
                  "", "| parameter | Spearman rho |", "|---|---|"]
        lines += [f"| {_label(n)} | {v:+.2f} |" for n, v in sorted(rho.items(), key=lambda kv: -abs(kv[1]))]
    (out_dir / "worst_case.md").write_text("\n".join(lines) + "\n")
    _plot(records, list(methods), out_dir / "worst_case.png")
    return worst


def _plot(records: list[dict], methods: list[str], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["reference"] + list(bounds("sine"))
    cols, rows = 6, math.ceil(len(names) / 6)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), sharey=True)
    kinds = list(REFERENCE_KINDS)
    colours = dict(zip(methods, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, name in zip(axes.flat, names):
        for m in methods:
            for stage, marker in (("random", "o"), ("refine", "x")):
                rs = [r for r in records if r["stage"] == stage and name in r["point"]]
                x = [kinds.index(r["point"]["reference"]) if name == "reference" else _shown(name, r["point"])
                     for r in rs]
                ax.scatter(x, [r["margins"][m] for r in rs], s=8, marker=marker, color=colours[m], alpha=0.6,
                           label=f"{m} ({stage})")
        ax.axhline(1.0, color="k", ls=":", lw=1)
        ax.set_xlabel(_label(name), fontsize=8)
        if name == "reference":
            ax.set_xticks(range(len(kinds)), kinds, fontsize=7, rotation=30)
        ax.set_yscale("symlog", linthresh=0.1)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].set_ylabel("jam margin (>= 1: false alarm)")
    axes.flat[0].legend(fontsize=6)
    fig.suptitle("Worst-case search: jam margin of free runs against each parameter", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
