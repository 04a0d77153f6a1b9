"""``eha-fdd replay BAG --report OUT_DIR``: one recording's detector signals as a PNG, and an HTML
page embedding it with the JSON verdict, the parameters used and the input statistics.
"""
from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np

from ..core.params import DetectorParams
from ..core.spec import iter_fields
from ..io.recordings import RecordingError, Samples, check_bag_dir, unreadable

# both methods' indicators: thesis (variance AND mean abs(e)), stall (travel AND push)
PANELS = ("position", "error", "disturbance", "rate", "variance", "travel", "push", "jam")


def topic_counts(bag: str | Path) -> dict[str, tuple[str, int]]:
    """Each topic's (message type, message count), from the recording's metadata."""
    from rosbags.rosbag2 import Reader

    path = check_bag_dir(bag)
    try:
        with Reader(path) as reader:
            return {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    except Exception as exc:  # rosbags raises many types for damaged storage files
        raise unreadable(path, exc) from None


def stamp_holes(stamp_s: np.ndarray, sample_time_s: float) -> list[tuple[float, float, int]]:
    """(last stamp before, first stamp after, samples missing) of every hole in the 1 ms sequence:
    where dropped or never-recorded samples are.
    """
    steps = np.diff(stamp_s)
    idx = np.flatnonzero(steps > 1.5 * sample_time_s)
    return [(float(stamp_s[i]), float(stamp_s[i + 1]), int(round(steps[i] / sample_time_s)) - 1) for i in idx]


def input_statistics(bag: str | Path, s: Samples, det_params: DetectorParams) -> dict:
    """What went into the detector: counts, timing, holes and the value ranges."""
    n = len(s.stamp_s)
    dt = det_params.detection.sample_time_s
    holes = stamp_holes(s.stamp_s, dt)
    span = float(s.stamp_s[-1] - s.stamp_s[0]) if n else 0.0

    def rng(a):
        a = np.asarray(a, dtype=float)
        a = a[np.isfinite(a)]
        return [float(a.min()), float(a.max())] if a.size else None

    return {
        "samples": n, "dropped": s.dropped,
        "first_stamp_s": float(s.stamp_s[0]) if n else None, "last_stamp_s": float(s.stamp_s[-1]) if n else None,
        "sample_rate_hz": round((n - 1) / span, 3) if span > 0 else None,
        "holes": len(holes), "missing_samples": sum(h[2] for h in holes),
        "longest_hole_s": max((b - a for a, b, _ in holes), default=0.0),
        "observer_restarts": sum(1 for a, b, _ in holes if b - a > det_params.service.max_gap_s),
        "topics": {t: {"type": mt, "messages": c} for t, (mt, c) in topic_counts(bag).items()},
        "ranges": {"position_m": rng(s.position_m), "reference_m": rng(s.reference_m),
                   "speed_rad_per_s": rng(s.speed_rad_per_s), "torque_n_m": rng(s.torque_n_m),
                   **({"load_force_n": rng(s.load_force_n)} if s.load_force_n is not None else {})},
    }


def plot_recording(path: Path, title: str, s: Samples, out: dict, det_params: DetectorParams) -> None:
    """The report figure: bench.plots' panels for one run, plus the jam stamp, the holes in the
    stamps (dropped/missing samples) and where the decision was not armed.
    """
    import matplotlib.pyplot as plt

    from ..studies.plots import draw_run, finish_panels, panel_figure

    d = det_params.detection
    t = s.stamp_s
    fig, ax = panel_figure(PANELS, 18)
    ax["position"].plot(t, s.reference_m * 1e3, "k--", lw=1, label="reference")
    load = s.load_force_n if s.load_force_n is not None and np.isfinite(s.load_force_n).any() else None
    draw_run(ax, t, s.position_m, out, "tab:red" if out["jam_index"] >= 0 else "tab:blue", "detector", load)
    k = out["jam_index"]
    holes = stamp_holes(t, d.sample_time_s)
    for a in ax.values():
        if k >= 0:
            a.axvline(t[k], color="tab:red", ls="--", lw=1)
        for lo, hi, _ in holes:
            colour = "tab:purple" if hi - lo > det_params.service.max_gap_s else "tab:orange"
            a.axvspan(lo, hi, color=colour, alpha=0.35, lw=0)
            a.axvline(lo, color=colour, alpha=0.5, lw=0.8)  # a one-sample hole is narrower than a pixel
    ax["jam"].fill_between(t, 0, 1, where=~out["armed"], step="post", color="grey", alpha=0.2,
                           label="not armed (warm-up, windows filling)")
    if k >= 0:
        ax["jam"].annotate(f"JAM at stamp {t[k]:.3f} s", (t[k], 1.0), xytext=(6, -14),
                           textcoords="offset points", color="tab:red", fontsize=9)
    armed_var = out["variance_n2_per_s2"][out["armed"]]
    low = min(d.variance_threshold_n2_per_s2 * 1e-4, float(np.nanmin(armed_var)) if armed_var.size else np.inf)
    ax["variance"].set_ylim(bottom=max(low, 1e-6))
    finish_panels(ax, d)
    ax["jam"].set_xlabel("header.stamp [s]   (orange: missing/dropped samples; purple: gap > "
                         "service.max_gap_s, observer restarted)")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_report(out_dir: str | Path, bag: str | Path, s: Samples, out: dict, verdict: dict,
                 det_params: DetectorParams) -> Path:
    """Write ``<bag name>.png`` and ``<bag name>.html`` into ``out_dir``; return the HTML path."""
    bag, out_dir = Path(bag), Path(out_dir)
    if not len(s.stamp_s):
        raise RecordingError(f"recording '{bag}': no complete sample, nothing to report")
    out_dir.mkdir(parents=True, exist_ok=True)
    stats = input_statistics(bag, s, det_params)
    name = bag.resolve().name
    png = out_dir / f"{name}.png"
    verdict_text = (f"JAM at stamp {verdict['jam_stamp']:.3f} s" if verdict["jam"] else "no jam")
    plot_recording(png, f"{name}: {verdict_text}; {verdict['samples']} samples, {verdict['dropped']} dropped, "
                   f"{verdict['duration_s']:.3f} s", s, out, det_params)
    params = "".join(f"<tr><td><code>{n}</code></td><td>{html.escape(json.dumps(v))}</td>"
                     f"<td>{html.escape(f.metadata['unit'])}</td><td>{html.escape(f.metadata['source'])}</td></tr>"
                     for n, f, v in iter_fields(det_params))
    topics = "".join(f"<tr><td><code>{t}</code></td><td>{v['type']}</td><td>{v['messages']}</td></tr>"
                     for t, v in stats["topics"].items())
    ranges = "".join(f"<tr><td>{k}</td><td>{'-' if r is None else f'{r[0]:.6g}'}</td>"
                     f"<td>{'-' if r is None else f'{r[1]:.6g}'}</td></tr>" for k, r in stats["ranges"].items())
    summary = {k: v for k, v in stats.items() if k not in ("topics", "ranges")}
    image = base64.b64encode(png.read_bytes()).decode()
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>eha_fdd replay: {html.escape(name)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;font-size:13px}} pre{{background:#f4f4f4;padding:6px}}</style>
</head><body>
<h1>{html.escape(name)}: {verdict_text}</h1>
<p>recording <code>{html.escape(str(bag))}</code></p>
<h2>Verdict (<code>eha-fdd replay --json</code>)</h2><pre id="verdict">{html.escape(json.dumps(verdict))}</pre>
<img alt="detector signals" src="data:image/png;base64,{image}" style="width:100%">
<h2>Input statistics</h2><pre id="statistics">{html.escape(json.dumps(summary, indent=1))}</pre>
<table><tr><th>topic</th><th>type</th><th>messages</th></tr>{topics}</table>
<h3>Ranges (complete samples)</h3><table><tr><th>signal [SI]</th><th>min</th><th>max</th></tr>{ranges}</table>
<h2>Parameters used</h2><table><tr><th>parameter</th><th>value</th><th>unit</th><th>source</th></tr>{params}</table>
</body></html>
"""
    page_path = out_dir / f"{name}.html"
    page_path.write_text(page)
    return page_path
