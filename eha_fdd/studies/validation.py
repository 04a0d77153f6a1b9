"""The observer validation experiment of Section 5.1.3 (Figs. 5.6-5.17) on the bench.

The EHA holds 100 mm from t = 6 s while the load simulator applies +-14 kN offsets with 1-2 kN
sines at 0.5-2 Hz (``scenarios.observer_validation``). Three observers estimate the load from
the same run: the EHA's sensorless one (Section 5.1.2), the EHA's with pressure feedback, and
the load simulator's (Section 5.1.1, pressure feedback). Each is compared with what the bench
measures (or, for the velocity, with its true value: the thesis compared with a Kalman filter).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from ..core.params import DetectorParams
from ..core.pipeline import LoadSimEstimator, make_estimator
from ..core.residuals import RateFilter
from ..bench.params import BenchParams
from ..bench.scenarios import observer_validation
from ..bench.simulate import simulate

SETTLED_S = 7.0   # errors from here: the move to 100 mm is over (Fig. 5.6)
# load bins [N] of the shuttle-valve table: partially open below ~2 kN (7-8 bar, Section 3.2)
LOAD_BINS_N = (-16e3, -3e3, -2e3, -1e3, 0.0, 1e3, 2e3, 3e3, 16e3)


def run_observers(det: DetectorParams, sig: dict) -> dict[str, np.ndarray]:
    """Estimates over the bench signals ``sig``: ``<signal>_<mode>`` arrays (modes sensorless,
    pressure, load_sim) and the measured counterparts ``<signal>_measured``.
    """
    T = det.detection.sample_time_s
    inputs = list(zip(sig["torque_n_m"], sig["position_m"], sig["speed_rad_per_s"], sig["reference_m"],
                      sig["pressure_a_pa"], sig["pressure_b_pa"]))
    out: dict[str, np.ndarray] = {}
    for mode, pf in (("sensorless", "off"), ("pressure", "on")):
        est = make_estimator(det.eha, dataclasses.replace(det.observer, pressure_feedback=pf), det.detection)
        rows = []
        for r in inputs:
            e = est.step(*r)
            z = est.last_state
            rows.append((z[0], e.velocity_m_per_s, e.disturbance_n, e.rate_n_per_s)
                        + ((z[2], z[3]) if mode == "sensorless" else ()))
        cols = np.array(rows).T
        for name, col in zip(("position_m", "velocity_m_per_s", "disturbance_n", "rate_n_per_s",
                              "load_pressure_pa", "motor_speed_rad_per_s"), cols):
            out[f"{name}_{mode}"] = col
    ls = LoadSimEstimator.from_params(det.load_sim, det.load_sim_observer, T)
    out["disturbance_n_load_sim"] = np.array([ls.step(*r) for r in zip(
        sig["valve_command"], sig["load_sim_position_m"], sig["load_sim_pressure_a_pa"],
        sig["load_sim_pressure_b_pa"])])
    rate = RateFilter(det.detection.rate_cutoff_hz, T)
    out["rate_n_per_s_load_sim"] = np.array([rate.step(v) for v in out["disturbance_n_load_sim"]])
    a = det.eha.area_ratio
    out["position_m_measured"] = sig["position_m"]
    out["velocity_m_per_s_measured"] = sig["true_velocity_m_per_s"]
    out["load_pressure_pa_measured"] = sig["pressure_a_pa"] - sig["pressure_b_pa"]
    out["piston_pressure_pa_measured"] = sig["pressure_a_pa"] - a * sig["pressure_b_pa"]
    out["motor_speed_rad_per_s_measured"] = sig["speed_rad_per_s"]
    out["disturbance_n_measured"] = sig["load_force_n"]
    rate = RateFilter(det.detection.rate_cutoff_hz, T)   # the same filter, so the rates compare
    out["rate_n_per_s_measured"] = np.array([rate.step(v) for v in sig["load_force_n"]])
    return out


SIGNALS = (("position_m", "position [mm]", 1e3), ("velocity_m_per_s", "velocity [mm/s]", 1e3),
           ("load_pressure_pa", "load pressure p_a - p_b [MPa]", 1e-6),
           ("motor_speed_rad_per_s", "motor speed [rad/s]", 1.0),
           ("disturbance_n", "disturbance force [kN]", 1e-3), ("rate_n_per_s", "disturbance rate [kN/s]", 1e-3))
MODES = ("sensorless", "pressure", "load_sim")


def error_table(t: np.ndarray, est: dict[str, np.ndarray], settled_s: float = SETTLED_S) -> list[dict]:
    """RMS and max |estimate - measured| per signal and mode, from ``settled_s`` on (SI)."""
    settled = t >= settled_s
    rows = []
    for name, _, _ in SIGNALS:
        for mode in MODES:
            key = f"{name}_{mode}"
            if key in est:
                e = (est[key] - est[f"{name}_measured"])[settled]
                rows.append(dict(signal=name, mode=mode, rms=float(np.sqrt(np.mean(e * e))),
                                 max=float(np.max(np.abs(e))), mean=float(np.mean(e))))
    return rows


def shuttle_table(t: np.ndarray, est: dict[str, np.ndarray], settled_s: float = SETTLED_S) -> list[dict]:
    """Disturbance error by measured load: mean (offset) and standard deviation (what the rate
    sees) per bin, per EHA observer -- where the shuttle valve is partially open, the sensorless
    model's single loaded chamber is wrong.
    """
    settled = t >= settled_s
    load = est["disturbance_n_measured"][settled]
    rows = []
    for lo, hi in zip(LOAD_BINS_N[:-1], LOAD_BINS_N[1:]):
        sel = (load >= lo) & (load < hi)
        row = dict(low_n=lo, high_n=hi, samples=int(sel.sum()))
        for mode in ("sensorless", "pressure"):
            e = (est[f"disturbance_n_{mode}"][settled] - load)[sel]
            row[f"{mode}_mean"] = float(e.mean()) if e.size else float("nan")
            row[f"{mode}_std"] = float(e.std()) if e.size else float("nan")
        rows.append(row)
    return rows


def _markdown(errors: list[dict], shuttle: list[dict]) -> str:
    units = {name: (label.split("[")[1].rstrip("]"), scale) for name, label, scale in SIGNALS}
    lines = ["# Observer validation (Section 5.1.3, Figs. 5.6-5.17) on the bench", "",
             f"Errors from t = {SETTLED_S:g} s (EHA held at 100 mm); velocity against the bench's true "
             "velocity, load pressure against measured p_a - p_b, disturbance against the load cell, "
             "rate against the load cell through the same 20 Hz filter and difference.", "",
             "| signal | observer | RMS error | max error | mean error | unit |", "|---|---|---|---|---|---|"]
    for r in errors:
        unit, scale = units[r["signal"]]
        lines.append(f"| {r['signal']} | {r['mode']} | {r['rms'] * scale:.4g} | {r['max'] * scale:.4g} | "
                     f"{r['mean'] * scale:.4g} | {unit} |")
    lines += ["", "## Disturbance error by load (shuttle valve)", "",
              "| load [kN] | samples | sensorless mean / std [N] | pressure feedback mean / std [N] |",
              "|---|---|---|---|"]
    for r in shuttle:
        lines.append(f"| {r['low_n'] / 1e3:+g} .. {r['high_n'] / 1e3:+g} | {r['samples']} | "
                     f"{r['sensorless_mean']:.0f} / {r['sensorless_std']:.0f} | "
                     f"{r['pressure_mean']:.0f} / {r['pressure_std']:.0f} |")
    return "\n".join(lines) + "\n"


def _plots(t: np.ndarray, sig: dict, est: dict, out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {"measured": dict(color="k", lw=1.2), "sensorless": dict(color="tab:blue", lw=0.9),
              "pressure": dict(color="tab:red", lw=0.9), "load_sim": dict(color="tab:green", lw=0.9, ls="--")}
    labels = {"measured": "measured", "sensorless": "EHA, without pressure feedback",
              "pressure": "EHA, with pressure feedback", "load_sim": "load simulator (pressure feedback)"}
    figs = {"reference": "Figs. 5.6-5.7", "position_m": "Fig. 5.8", "velocity_m_per_s": "Fig. 5.9",
            "load_pressure_pa": "Fig. 5.10", "motor_speed_rad_per_s": "Fig. 5.11",
            "disturbance_n": "Figs. 5.12-5.15", "rate_n_per_s": "Figs. 5.16-5.17"}
    paths = []

    def save(fig, name):
        fig.tight_layout()
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)

    fig, ax = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    ax[0].plot(t, sig["reference_m"] * 1e3, "k", lw=1)
    ax[0].set_title(f"EHA position reference [mm] ({figs['reference']})", fontsize=10)
    ax[1].plot(t, sig["load_force_n"] / 1e3, "k", lw=0.8)
    ax[1].set_title("load-simulator force (load cell) [kN]", fontsize=10)
    ax[1].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    save(fig, "validation-reference")
    zoom = (t >= 18.0) & (t <= 30.0)   # +14 kN with 2 kN at 2 Hz, then the zero-offset pieces
    for name, label, scale in SIGNALS:
        modes = [m for m in ("measured",) + MODES if f"{name}_{m}" in est]
        fig, ax = plt.subplots(2, 1, figsize=(11, 7))
        for a, sel, title in ((ax[0], slice(None), ""), (ax[1], zoom, " (zoom 18-30 s)")):
            for m in modes:
                a.plot(t[sel], est[f"{name}_{m}"][sel] * scale, label=labels[m], **styles[m])
            a.set_title(f"{label}{title} ({figs[name]})", fontsize=10)
            a.grid(True, alpha=0.3)
            a.legend(fontsize=7, loc="upper right")
        if name == "rate_n_per_s":
            span = 1.5 * np.percentile(np.abs(est["rate_n_per_s_measured"][t >= SETTLED_S]), 99.9) * scale
            for a in ax:
                a.set_ylim(-span, span)
        ax[1].set_xlabel("time [s]")
        save(fig, f"validation-{name}")
    settled = t >= SETTLED_S
    fig, ax = plt.subplots(figsize=(9, 5))
    load = est["disturbance_n_measured"][settled]
    for m in ("sensorless", "pressure"):
        ax.plot(load / 1e3, (est[f"disturbance_n_{m}"][settled] - load) / 1e3, ".", ms=1, color=styles[m]["color"],
                label=labels[m])
    ax.axvspan(-2, 2, color="grey", alpha=0.15, label="shuttle valve partially open (< 7-8 bar)")
    ax.set_xlabel("load cell force [kN]")
    ax.set_ylabel("estimate - load cell [kN]")
    ax.set_title("disturbance error against load: the shuttle-valve effect (Section 5.1.3)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, markerscale=10)
    save(fig, "validation-shuttle")
    return paths


def validate(det: DetectorParams, bench: BenchParams | None, out_dir: Path) -> dict:
    """Simulate the run, estimate, write ``validation.md``/``.json`` and the figures in ``out_dir``."""
    sig = simulate(observer_validation(), bench)
    t = sig["t"]
    est = run_observers(det, sig)
    errors, shuttle = error_table(t, est), shuttle_table(t, est)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "validation.json").write_text(json.dumps(dict(errors=errors, shuttle=shuttle), indent=1) + "\n")
    (out_dir / "validation.md").write_text(_markdown(errors, shuttle))
    figures = _plots(t, sig, est, out_dir)
    return dict(errors=errors, shuttle=shuttle, figures=[str(p) for p in figures])
