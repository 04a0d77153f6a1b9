"""Detector figures: the thesis-style case pair (Figs. 5.23-5.28), and the panels it shares with
the replay report (``eha_fdd.app.report``): one run's signals drawn onto named axes.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.params import DetectionParams, DetectorParams
from ..bench.params import BenchParams
from ..bench.scenarios import table_case
from .table import evaluate_case

TITLES = {
    "position": "EHA position [mm] (Figs. 5.23-5.24)",
    "disturbance": "estimated disturbance [kN]",
    "rate": "rate of the estimated disturbance [kN/s] (Fig. 5.25)",
    "variance": "variance of the disturbance rate [(N/s)^2] (Fig. 5.26)",
    "error": "moving average of |reference - position| [mm] (Fig. 5.27)",
    "travel": "stall travel: reference away from the held rod [mm] (method stall)",
    "push": "stall push: disturbance change towards the reference [kN] (method stall)",
    "jam": "jam flag (Fig. 5.28)",
}


def panel_figure(names: tuple[str, ...], height_in: float):
    """A figure with one shared-time panel per name (keys of TITLES); returns (fig, {name: axes})."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(len(names), 1, figsize=(10, height_in), sharex=True)
    return fig, dict(zip(names, ax))


def draw_run(axes: dict, t: np.ndarray, position_m: np.ndarray, out: dict, colour: str, label: str,
             load_force_n: np.ndarray | None = None) -> None:
    """One run's position and detector outputs (``Detector.run``) onto whichever panels exist."""
    panels = {"position": (position_m * 1e3, "plot"), "disturbance": (out["disturbance_n"] / 1e3, "plot"),
              "rate": (out["rate_n_per_s"] / 1e3, "plot"), "variance": (out["variance_n2_per_s2"], "semilogy"),
              "error": (out["error_mean_m"] * 1e3, "plot"), "travel": (out["stall_travel_m"] * 1e3, "plot"),
              "push": (out["stall_push_n"] / 1e3, "plot")}
    for name, (y, how) in panels.items():
        if name in axes:
            getattr(axes[name], how)(t, y, color=colour, lw=0.6 if name == "rate" else 1, label=label)
    if "jam" in axes:
        axes["jam"].step(t, out["jam"].astype(int), where="post", color=colour, lw=1.5, label=label)
    if load_force_n is not None and "disturbance" in axes:
        axes["disturbance"].plot(t, load_force_n / 1e3, color="k", lw=0.8, alpha=0.6, label="load cell")


def finish_panels(axes: dict, detection: DetectionParams) -> None:
    """Thresholds dotted, titles, grids, legends."""
    if "variance" in axes:
        axes["variance"].axhline(detection.variance_threshold_n2_per_s2, color="k", ls=":", label="threshold tau")
    if "error" in axes:
        axes["error"].axhline(detection.error_threshold_m * 1e3, color="k", ls=":", label="threshold tau_j")
    if "travel" in axes:
        axes["travel"].axhline(detection.stall_travel_threshold_m * 1e3, color="k", ls=":", label="threshold")
    if "push" in axes:
        axes["push"].axhline(detection.stall_push_threshold_n / 1e3, color="k", ls=":", label="threshold")
    if "jam" in axes:
        axes["jam"].set_yticks([0, 1])
    for name, a in axes.items():
        a.set_title(TITLES[name], fontsize=10)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="upper left")


def plot_case_pair(case: int, det_params: DetectorParams, bench_params: BenchParams, out_dir: Path,
                   counterpart: bool = False) -> Path:
    """Write ``case<N>.png``: reference/position, disturbance rate, its variance, moving
    average of |e| (thresholds dashed) and the jam flag, for the jammed and the free run.
    """
    import matplotlib.pyplot as plt

    odd = case if case % 2 else case - 1
    runs = [evaluate_case(table_case(n, counterpart), det_params, bench_params, keep_signals=True)
            for n in (odd, odd + 1)]
    fig, ax = panel_figure(("position", "rate", "variance", "error", "jam"), 12)
    colours = {True: "tab:red", False: "tab:blue"}
    first = runs[0][1]
    ax["position"].plot(first["t"], first["reference_m"] * 1e3, "k--", lw=1, label="reference")
    for res, sig, out in runs:
        label = f"{res.name}: {'jammed' if res.jammed else 'free'}, {res.load_n / 1e3:g} kN"
        draw_run(ax, sig["t"], sig["position_m"], out, colours[res.jammed], label)
    finish_panels(ax, det_params.detection)
    sc = runs[0][0]
    motion = table_case(odd).motion_start_s
    for a in ax.values():
        a.axvline(motion, color="grey", lw=0.8)
    ax["jam"].set_xlabel("time [s] (load from 19 s, lock at 19.7 s in the jammed run, motion from 20 s)")
    lo = np.nanpercentile(runs[1][2]["rate_n_per_s"], 0.5) / 1e3
    hi = np.nanpercentile(runs[1][2]["rate_n_per_s"], 99.5) / 1e3
    span = max(abs(lo), abs(hi), 1.0) * 20
    ax["rate"].set_ylim(-span, span)
    ax["position"].set_xlim(first["t"][0] + 1.5, first["t"][-1])
    fig.suptitle(f"Table 5.1 cases {odd}-{odd + 1}{' (counterparts)' if counterpart else ''}: "
                 f"{sc.name} detection at {sc.detection_s if sc.detection_s is None else round(sc.detection_s, 3)} s "
                 "after motion start", fontsize=11)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"case{odd}-{odd + 1}{'-counterpart' if counterpart else ''}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
