"""Tables 5.2/5.3 reproduced on the bench, beside the thesis's numbers, and threshold calibration."""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass

import numpy as np

from ..core.params import DetectorParams
from ..core.pipeline import Detector
from ..engine import Engine
from ..io.progress import bar
from ..bench.params import BenchParams
from ..bench.scenarios import Scenario, table_case
from ..bench.simulate import simulate

# Tables 5.2 (sine) and 5.3 (sawtooth): case pair -> (variance jammed, variance free [(N/s)^2],
# moving average of |e| jammed, free [mm], detection time [s])
THESIS_RESULTS = {
    (1, 2): (7.2e5, 6e4, 0.09, 0.025, 0.62),
    (3, 4): (9.1e5, 5e4, 0.17, 0.022, 0.51),
    (5, 6): (10e5, 5e4, 0.28, 0.02, 0.47),
    (7, 8): (6.6e5, 6.5e4, 0.06, 0.023, 0.68),
    (9, 10): (9e5, 6e4, 0.14, 0.02, 0.66),
    (11, 12): (9.6e5, 6e4, 0.23, 0.025, 0.62),
}


@dataclass
class CaseResult:
    name: str
    jammed: bool
    load_n: float
    max_variance: float        # max over the motion phase, (N/s)^2
    max_error_mean_m: float    # max over the motion phase
    detection_s: float | None  # jam flag time after motion start (negative: before it), None if never

    @property
    def correct(self) -> bool:
        return (self.detection_s is not None and self.detection_s >= 0) if self.jammed \
            else self.detection_s is None


def detect(signals: dict, det_params: DetectorParams) -> dict:
    """Run the detector over simulated ``signals``; the chamber pressures are used as
    ``observer.pressure_feedback`` says (never with ``off``).
    """
    return Detector(det_params).run(signals["torque_n_m"], signals["position_m"],
                                    signals["speed_rad_per_s"], signals["reference_m"],
                                    pressure_a_pa=signals["pressure_a_pa"], pressure_b_pa=signals["pressure_b_pa"])


def evaluate_case(scenario: Scenario, det_params: DetectorParams, bench_params: BenchParams,
                  keep_signals: bool = False):
    sig = simulate(scenario, bench_params)
    out = detect(sig, det_params)
    t = sig["t"]
    motion = t >= scenario.motion_start_s
    k = out["jam_index"]
    res = CaseResult(scenario.name, scenario.jammed, scenario.load_n,
                     float(np.nanmax(out["variance_n2_per_s2"][motion])),
                     float(np.max(out["error_mean_m"][motion])),
                     None if k < 0 else float(t[k] - scenario.motion_start_s))
    return (res, sig, out) if keep_signals else res


def _evaluate(job):
    return evaluate_case(*job)


def run_table(det_params: DetectorParams, bench_params: BenchParams, counterparts: bool = True,
              workers: int = 2) -> list[CaseResult]:
    """All 12 cases of Table 5.1 (and their counterparts), in parallel processes."""
    scenarios = [table_case(n) for n in range(1, 13)]
    if counterparts:
        scenarios += [table_case(n, counterpart=True) for n in range(1, 13)]
    jobs = [(s, det_params, bench_params) for s in scenarios]
    with Engine("local", workers) as pool:
        return list(bar(pool.map(_evaluate, jobs), total=len(jobs), desc="table", unit="case"))


def _fmt_time(r: CaseResult) -> str:
    if r.detection_s is None:
        return "-"
    return f"{r.detection_s:.3f}" if r.detection_s >= 0 else f"FALSE ALARM {r.detection_s:+.3f}"


def format_markdown(results: list[CaseResult]) -> str:
    """Thesis layout (one row per case pair) with the thesis's numbers beside ours."""
    by_name = {r.name: r for r in results}
    lines = ["| cases | input | variance of disturbance rate [(N/s)^2] jammed / free: bench (thesis) "
             "| moving average of abs(e) [mm] jammed / free: bench (thesis) | detection time [s]: bench (thesis) |",
             "|---|---|---|---|---|"]
    for (j, f), (vj, vf, ej, ef, td) in THESIS_RESULTS.items():
        rj, rf = by_name[f"case{j}"], by_name[f"case{f}"]
        sc = table_case(j)
        lines.append(f"| {j}-{f} | {sc.amplitude_m * 1e3:.2f} mm {sc.reference} {sc.frequency_hz:g} Hz "
                     f"| {rj.max_variance:.2g} ({vj:.2g}) / {rf.max_variance:.2g} ({vf:.2g}) "
                     f"| {rj.max_error_mean_m * 1e3:.3f} ({ej}) / {rf.max_error_mean_m * 1e3:.3f} ({ef}) "
                     f"| {_fmt_time(rj)} ({td}){'' if rf.correct else '; free: ' + _fmt_time(rf)} |")
    extra = [r for r in results if r.name.endswith("counterpart")]
    if extra:
        lines += ["", "Counterparts the thesis never ran (odd cases free at 14 kN, even cases jammed at 4 kN):", "",
                  "| case | jammed | load [kN] | max variance [(N/s)^2] | max moving average abs(e) [mm] "
                  "| detection time [s] | correct |", "|---|---|---|---|---|---|---|"]
    for r in extra:
        lines.append(f"| {r.name} | {r.jammed} | {r.load_n / 1e3:g} | {r.max_variance:.2g} "
                     f"| {r.max_error_mean_m * 1e3:.3f} | {_fmt_time(r)} | {'yes' if r.correct else 'NO'} |")
    ok = sum(r.correct for r in results)
    lines += ["", f"Classified correctly: {ok} of {len(results)}."]
    return "\n".join(lines) + "\n"


def format_csv(results: list[CaseResult]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["case", "jammed", "load_n", "max_variance_n2_per_s2", "max_error_mean_m", "detection_s", "correct"])
    for r in results:
        w.writerow([r.name, r.jammed, r.load_n, f"{r.max_variance:.6g}", f"{r.max_error_mean_m:.6g}",
                    "" if r.detection_s is None else f"{r.detection_s:.3f}", r.correct])
    return buf.getvalue()


def calibrate(outputs: list[dict], armed: list[np.ndarray], variance_factor: float = 3.0,
              error_factor: float = 1.25, push_factor: float = 1.25,
              travel_threshold_m: float | None = None) -> tuple[float, float, float | None, dict]:
    """Thresholds from nominal (unjammed) runs only: factor x the largest armed indicator.

    ``outputs`` are detector outputs (``Detector.run``), ``armed`` masks of the samples
    where the detector could decide. The stall push is calibrated only where it decides: the
    largest push over armed samples whose stall travel reached ``travel_threshold_m`` (None
    when no nominal sample got there: the data say nothing about it). Returns (tau_variance,
    tau_error, tau_push or None, report).
    """
    if not outputs:
        raise ValueError("calibration needs at least one nominal recording")
    vmax = max(float(np.nanmax(o["variance_n2_per_s2"][a])) for o, a in zip(outputs, armed))
    emax = max(float(np.max(o["error_mean_m"][a])) for o, a in zip(outputs, armed))
    travel = travel_threshold_m if travel_threshold_m is not None else math.inf
    pushes = [o["stall_push_n"][a & (o["stall_travel_m"] >= travel)] for o, a in zip(outputs, armed)]
    pmax = max((float(p.max()) for p in pushes if p.size), default=None)
    report = dict(rule=f"tau = factor x max over nominal runs (variance x{variance_factor:g}, "
                       f"error x{error_factor:g}, stall push x{push_factor:g} where the travel reached its "
                       f"threshold)", nominal_runs=len(outputs),
                  max_variance_n2_per_s2=vmax, max_error_mean_m=emax, max_push_with_travel_n=pmax)
    return (variance_factor * vmax, error_factor * emax, None if pmax is None else push_factor * max(pmax, 0.0),
            report)
