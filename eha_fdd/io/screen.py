"""Fleet screening: every rosbag2 recording under some roots, one replay verdict each, as JSON lines.

A line is ``eha-fdd replay --json``'s object for that recording (the same code: ``replay``'s
streamed batches) plus ``"bag"`` (its path as found under the root) and ``"margin"`` (how close it
came to the jam flag, ``pipeline.jam_margin``; null if never armed), or ``"bag"`` and ``"error"``
(replay's one-line error) for a recording that cannot be screened. Lines are appended as
recordings finish, so a stopped screening resumes where it stopped: recordings already in the
file are skipped, and nothing in it is rewritten.
"""
from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..core.params import DetectorParams
from ..core.spec import ParameterError
from ..engine import Engine
from .progress import bar
from .recordings import RecordingError, storage_files
from .replay import replay_with_margin

METADATA = "metadata.yaml"
SUMMARY_COLUMNS = ("recordings", "jammed", "free", "errors", "samples", "dropped samples", "hours screened")


def find_recordings(roots: list[str | Path]) -> list[Path]:
    """Every directory holding a metadata.yaml under each root (a root may be one itself), following
    symbolic links; each real directory once (a link loop, or a second link to a recording, is not
    screened twice); sorted by path within a root. A recording's own subdirectories are not searched.
    """
    found, seen = [], set()
    for root in map(Path, roots):
        if not root.is_dir():
            raise RecordingError(f"screen root '{root}': no such directory")
        for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
            dirnames.sort()
            real = os.path.realpath(dirpath)
            if real in seen:
                dirnames[:] = []
                continue
            seen.add(real)
            if METADATA in filenames:
                found.append(Path(dirpath))
                dirnames[:] = []
    return found


def _stored_bytes(bag: str) -> int:
    """Bytes of a recording's storage files (0 where they cannot be listed: its line will say why)."""
    try:
        return sum(f.stat().st_size for f in storage_files(Path(bag)))
    except OSError:
        return 0


def screen_one(job: tuple[str, DetectorParams]) -> dict:
    """One recording's line (module docstring). Runs in a worker: a module-level function."""
    bag, det_params = job
    try:
        verdict, margin = replay_with_margin(bag, det_params)
    except (RecordingError, ParameterError) as exc:   # what replay reports in one line, exit 2
        return {"bag": bag, "error": str(exc)}
    return {"bag": bag, **verdict, "margin": margin}


def read_lines(out_file: Path) -> list[dict]:
    """The screening lines of ``out_file`` (none if it does not exist yet). A line that is not a JSON
    object with a "bag" (a run killed mid-write) is ignored: its recording is screened again.
    """
    if not out_file.exists():
        return []
    lines = []
    for text in out_file.read_text().splitlines():
        try:
            line = json.loads(text)
        except ValueError:
            continue
        if isinstance(line, dict) and isinstance(line.get("bag"), str):
            lines.append(line)
    return lines


@dataclass
class Screened:
    found: int      # recordings under the roots
    skipped: int    # already in the file
    lines: list[dict]  # every line of the file afterwards, old and new


def screen(roots: list[str | Path], out_file: str | Path, det_params: DetectorParams, engine: Engine,
           on_line: Callable[[dict], None] | None = None) -> Screened:
    """Screen every recording under ``roots`` not already in ``out_file`` (JSON lines, appended as
    each finishes, in the order they finish) on ``engine``.
    """
    out_file = Path(out_file)
    bags = find_recordings(roots)
    if not bags:
        raise RecordingError(f"no rosbag2 recording (a directory with {METADATA}) under "
                             + ", ".join(f"'{r}'" for r in roots))
    old = read_lines(out_file)
    done = {line["bag"] for line in old}
    # the longest first: the last jobs to finish are then short ones, keeping every worker busy to the end
    todo = sorted((str(b) for b in bags if str(b) not in done), key=_stored_bytes, reverse=True)
    new = []
    with open(out_file, "a+b") as f:
        cut_short = f.seek(0, os.SEEK_END) and (f.seek(-1, os.SEEK_END), f.read(1))[1] != b"\n"
    with open(out_file, "a") as f:
        if cut_short:
            f.write("\n")       # a line cut short by a kill stays on its own line
        if todo:
            with engine:
                results = engine.as_completed(screen_one, [(b, det_params) for b in todo])
                for _, line in bar(results, total=len(todo), desc="screen", unit="bag"):
                    f.write(json.dumps(line) + "\n")
                    f.flush()
                    new.append(line)
                    if on_line:
                        on_line(line)
    return Screened(len(bags), len(bags) - len(todo), old + new)


def summarise(lines: list[dict]) -> dict:
    """The fleet's totals (``SUMMARY_COLUMNS``) over screening lines."""
    ok = [x for x in lines if "error" not in x]
    return {"recordings": len(lines), "jammed": sum(x["jam"] for x in ok), "free": sum(not x["jam"] for x in ok),
            "errors": len(lines) - len(ok), "samples": sum(x["samples"] for x in ok),
            "dropped samples": sum(x["dropped"] for x in ok),
            "hours screened": round(sum(x["duration_s"] for x in ok) / 3600, 4)}


def write_summary(lines: list[dict], out_dir: str | Path, closest: int = 10) -> list[Path]:
    """``fleet.md`` (totals, the jammed recordings, the free ones closest to a jam flag, the errors),
    ``fleet.csv`` (the totals) and ``fleet.png`` (jam stamps and margins across the recordings).
    """
    import csv

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = sorted(lines, key=lambda x: x["bag"])
    totals = summarise(lines)
    md = ["# Fleet screening", "", "| " + " | ".join(SUMMARY_COLUMNS) + " |", "|" + "---|" * len(SUMMARY_COLUMNS),
          "| " + " | ".join(str(totals[c]) for c in SUMMARY_COLUMNS) + " |"]
    jammed = [x for x in lines if x.get("jam")]
    md += ["", f"## Jammed ({len(jammed)})", "", "| recording | jam stamp [s] | margin | samples | dropped |",
           "|---|---|---|---|---|"]
    md += [f"| {x['bag']} | {x['jam_stamp']:.3f} | {_margin(x)} | {x['samples']} | {x['dropped']} |" for x in jammed]
    free = sorted((x for x in lines if x.get("jam") is False), key=lambda x: -(x["margin"] or -math.inf))
    md += ["", f"## Free recordings closest to a jam flag (margin >= 1 flags; {min(closest, len(free))} of "
           f"{len(free)})", "", "| recording | margin | samples | dropped |", "|---|---|---|---|"]
    md += [f"| {x['bag']} | {_margin(x)} | {x['samples']} | {x['dropped']} |" for x in free[:closest]]
    errors = [x for x in lines if "error" in x]
    md += ["", f"## Errors ({len(errors)})", "", "| recording | error |", "|---|---|"]
    md += [f"| {x['bag']} | {x['error'].replace('|', '/')} |" for x in errors]
    paths = [out_dir / "fleet.md", out_dir / "fleet.csv", out_dir / "fleet.png"]
    paths[0].write_text("\n".join(md) + "\n")
    with open(paths[1], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SUMMARY_COLUMNS)
        w.writerow([totals[c] for c in SUMMARY_COLUMNS])
    _plot(lines, paths[2])
    return paths


def _margin(line: dict) -> str:
    return "-" if line.get("margin") is None else f"{line['margin']:.3g}"


def _plot(lines: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = range(len(lines))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    jam = [(i, ln["jam_stamp"]) for i, ln in zip(x, lines) if ln.get("jam")]
    top.scatter([i for i, _ in jam], [s for _, s in jam], s=14, color="tab:red")
    top.set_ylabel("jam stamp [s]")
    top.set_title(f"{len(lines)} recordings: {len(jam)} jammed, "
                  f"{sum('error' in ln for ln in lines)} errors (grey)")
    for colour, pick in (("tab:red", True), ("tab:blue", False)):
        pts = [(i, ln["margin"]) for i, ln in zip(x, lines) if ln.get("jam") is pick and ln.get("margin") is not None]
        bottom.scatter([i for i, _ in pts], [m for _, m in pts], s=14, color=colour,
                       label="jammed" if pick else "free")
    for i, ln in zip(x, lines):
        if "error" in ln:
            for ax in (top, bottom):
                ax.axvline(i, color="0.8", lw=1)
    bottom.axhline(1.0, color="k", ls=":", lw=1)
    bottom.set_yscale("symlog", linthresh=0.1)
    bottom.set_ylabel("jam margin (>= 1: flag)")
    bottom.set_xlabel("recording (sorted by path)")
    bottom.legend(fontsize=8)
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
