"""Offline replay speed as a multiple of real time, beside plain rosbags decoding of the same bag.

    python benchmarks/replay_speed.py [BAG_DIR]     (default: bags/case9, 13 s at 1 kHz)
"""
import platform
import sys
import time
from pathlib import Path

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import Detector
from eha_fdd.recordings import REQUIRED, read_recording


def main(bag: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    t0 = time.perf_counter()
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic in REQUIRED]
        n_msgs = sum(1 for c, _, raw in reader.messages(connections=conns) if store.deserialize_cdr(raw, c.msgtype))
    decode = time.perf_counter() - t0
    t0 = time.perf_counter()
    s = read_recording(bag)
    read = time.perf_counter() - t0
    t0 = time.perf_counter()
    Detector(DetectorParams()).run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m, s.stamp_ns)
    detect = time.perf_counter() - t0
    span = float(s.stamp_s[-1] - s.stamp_s[0]) + 0.001
    print(f"machine: {platform.machine()}, CPython {platform.python_version()}; {bag}: {span:.1f} s, "
          f"{len(s.stamp_s)} samples, {n_msgs} messages on the 4 required topics")
    print(f"baseline rosbags deserialize_cdr: {decode:.2f} s = {span / decode:.0f}x real time")
    print(f"read_recording (decode + pairing): {read:.2f} s = {span / read:.0f}x real time "
          f"({read / decode:.2f}x the baseline)")
    print(f"detector run(): {detect:.2f} s = {span / detect:.0f}x real time")
    print(f"replay end to end: {span / (read + detect):.0f}x real time")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "bags" / "case9")
