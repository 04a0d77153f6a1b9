"""Offline replay of a recording: streamed in batches, so that memory does not grow with its
length -- except where chamber pressures are recorded and used (``observer.pressure_feedback``
not ``off``): they are joined to the samples by stamp over the whole recording.
"""
from __future__ import annotations

from pathlib import Path

from ..core.params import DetectorParams
from ..core.pipeline import Detector, jam_margin
from .recordings import Samples, check_samples, has_pressures, read_pressures, read_recording, stream_recording


def uses_pressures(bag: str | Path, det_params: DetectorParams) -> bool:
    return det_params.observer.pressure_feedback != "off" and has_pressures(bag)


def replay_whole(bag: str | Path, det_params: DetectorParams) -> tuple[Samples, dict]:
    """A recording's samples and the detector's batch output over them, all at once (gaps from
    the stamps; the chamber pressures where the recording has them and the parameters allow).
    """
    s = read_recording(bag, det_params.service, det_params.plausibility)
    check_samples(bag, s, det_params.detection.sample_time_s)
    # read_pressures gives None for a recording without pressure topics
    pa, pb = (None if det_params.observer.pressure_feedback == "off" else read_pressures(bag, s.stamp_ns)) \
        or (None, None)
    return s, Detector(det_params).run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m, s.stamp_ns,
                                       pressure_a_pa=pa, pressure_b_pa=pb)


def _batches(bag, det_params):
    """(samples, detector output or None when empty) per batch: ``stream_recording``'s batches with
    the detector's state carried across them (the whole-recording decisions, tested); the
    last batch's ``dropped`` is the total. One batch when pressures are used.
    """
    if uses_pressures(bag, det_params):
        yield replay_whole(bag, det_params)
        return
    detector, n, s = Detector(det_params), 0, None
    for s in stream_recording(bag, det_params.service, det_params.plausibility):
        if len(s.stamp_ns) and not n:  # the first samples tell the rate
            check_samples(bag, s, det_params.detection.sample_time_s)
        n += len(s.stamp_ns)
        # the vectorised path: the same decisions as step() on every tested run (core/batch.py)
        yield s, (detector.run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m, s.stamp_ns, fast=True)
                  if len(s.stamp_ns) else None)
    if not n:
        check_samples(bag, s, det_params.detection.sample_time_s)   # refuses: no complete sample


def verdict_of(batches, sample_time_s: float) -> dict:
    """The interface contract's ``eha-fdd replay --json`` object from (samples, output or None)
    batches in order; the last batch's ``dropped`` is the total.
    """
    n, first_s, last_s, jam_stamp, dropped = 0, None, None, None, 0
    for s, out in batches:
        dropped = s.dropped
        if out is None:
            continue
        if jam_stamp is None and out["jam_index"] >= 0:
            jam_stamp = float(s.stamp_s[out["jam_index"]])
        first_s = float(s.stamp_s[0]) if first_s is None else first_s
        last_s = float(s.stamp_s[-1])
        n += len(s.stamp_ns)
    duration = round(last_s - first_s + sample_time_s, 6) if n else 0.0
    return {"jam": jam_stamp is not None, "jam_stamp": jam_stamp, "samples": n, "dropped": dropped,
            "duration_s": duration}


def replay_verdict(bag: str | Path, det_params: DetectorParams) -> dict:
    """The contract's JSON object for a recording, streamed where it can be (``_batches``)."""
    return verdict_of(_batches(bag, det_params), det_params.detection.sample_time_s)


def replay_with_margin(bag: str | Path, det_params: DetectorParams) -> tuple[dict, float | None]:
    """``replay_verdict``'s object, from the same batches, and the recording's jam margin
    (``pipeline.jam_margin``: the largest over its armed samples, >= 1 where the flag rose;
    None if never armed).
    """
    margins = []

    def tapped(batches):
        for s, out in batches:
            if out is not None:
                margins.append(jam_margin(out, det_params.detection))
            yield s, out

    verdict = verdict_of(tapped(_batches(bag, det_params)), det_params.detection.sample_time_s)
    margin = max(margins, default=-float("inf"))
    return verdict, margin if margin > -float("inf") else None
