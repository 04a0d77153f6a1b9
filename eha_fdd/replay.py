"""Offline replay of a recording in batches, so that memory does not grow with its length."""
from __future__ import annotations

from pathlib import Path

from .core.params import DetectorParams
from .core.pipeline import Detector
from .recordings import check_samples, stream_recording


def replay_verdict(bag: str | Path, det_params: DetectorParams) -> dict:
    """The interface contract's ``eha-fdd replay --json`` object for a recording: the detector
    runs over ``stream_recording``'s batches one after another, its state carried across them,
    exactly as over the whole recording at once (tested)."""
    detector = Detector(det_params)
    n, first_s, last_s, jam_stamp, dropped = 0, None, None, None, 0
    s = None
    for s in stream_recording(bag, det_params.service, det_params.plausibility):
        dropped = s.dropped
        if not len(s.stamp_ns):
            continue
        if not n:  # the first samples tell the rate
            check_samples(bag, s, det_params.detection.sample_time_s)
        out = detector.run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m, s.stamp_ns)
        if jam_stamp is None and out["jam_index"] >= 0:
            jam_stamp = float(s.stamp_s[out["jam_index"]])
        first_s = float(s.stamp_s[0]) if first_s is None else first_s
        last_s = float(s.stamp_s[-1])
        n += len(s.stamp_ns)
    if not n:
        check_samples(bag, s, det_params.detection.sample_time_s)   # refuses: no complete sample
    duration = round(last_s - first_s + det_params.detection.sample_time_s, 6) if n else 0.0
    return {"jam": jam_stamp is not None, "jam_stamp": jam_stamp, "samples": n, "dropped": dropped,
            "duration_s": duration}
