"""Thesis-style figures (Figs. 5.23-5.28): a jammed and a free run of one case pair, overlaid."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.params import DetectorParams
from .params import BenchParams
from .scenarios import table_case
from .table import evaluate_case


def plot_case_pair(case: int, det_params: DetectorParams, bench_params: BenchParams, out_dir: Path,
                   counterpart: bool = False) -> Path:
    """Write ``case<N>.png``: reference/position, disturbance rate, its variance, moving
    average of |e| (thresholds dashed) and the jam flag, for the jammed and the free run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    odd = case if case % 2 else case - 1
    runs = [evaluate_case(table_case(n, counterpart), det_params, bench_params, keep_signals=True)
            for n in (odd, odd + 1)]
    d = det_params.detection
    fig, ax = plt.subplots(5, 1, figsize=(10, 12), sharex=True)
    colours = {True: "tab:red", False: "tab:blue"}
    first = runs[0][1]
    ax[0].plot(first["t"], first["reference_m"] * 1e3, "k--", lw=1, label="reference")
    for res, sig, out in runs:
        c, t = colours[res.jammed], sig["t"]
        label = f"{res.name}: {'jammed' if res.jammed else 'free'}, {res.load_n / 1e3:g} kN"
        ax[0].plot(t, sig["position_m"] * 1e3, color=c, lw=1, label=label)
        ax[1].plot(t, out["rate_n_per_s"] / 1e3, color=c, lw=0.6, label=label)
        ax[2].semilogy(t, out["variance_n2_per_s2"], color=c, lw=1, label=label)
        ax[3].plot(t, out["error_mean_m"] * 1e3, color=c, lw=1, label=label)
        ax[4].step(t, out["jam"].astype(int), where="post", color=c, lw=1.5, label=label)
    ax[2].axhline(d.variance_threshold_n2_per_s2, color="k", ls=":", label="threshold tau")
    ax[3].axhline(d.error_threshold_m * 1e3, color="k", ls=":", label="threshold tau_j")
    titles = ["EHA position [mm] (Figs. 5.23-5.24)", "rate of the estimated disturbance [kN/s] (Fig. 5.25)",
              "variance of the disturbance rate [(N/s)^2] (Fig. 5.26)",
              "moving average of |reference - position| [mm] (Fig. 5.27)", "jam flag (Fig. 5.28)"]
    for a, title in zip(ax, titles):
        a.set_title(title, fontsize=10)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="upper left")
    sc = runs[0][0]
    motion = table_case(odd).motion_start_s
    for a in ax:
        a.axvline(motion, color="grey", lw=0.8)
    ax[4].set_xlabel("time [s] (load from 19 s, lock at 19.7 s in the jammed run, motion from 20 s)")
    ax[4].set_yticks([0, 1])
    lo = np.nanpercentile(runs[1][2]["rate_n_per_s"], 0.5) / 1e3
    hi = np.nanpercentile(runs[1][2]["rate_n_per_s"], 99.5) / 1e3
    span = max(abs(lo), abs(hi), 1.0) * 20
    ax[1].set_ylim(-span, span)
    ax[0].set_xlim(first["t"][0] + 1.5, first["t"][-1])
    fig.suptitle(f"Table 5.1 cases {odd}-{odd + 1}{' (counterparts)' if counterpart else ''}: "
                 f"{sc.name} detection at {sc.detection_s if sc.detection_s is None else round(sc.detection_s, 3)} s "
                 "after motion start", fontsize=11)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"case{odd}-{odd + 1}{'-counterpart' if counterpart else ''}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
