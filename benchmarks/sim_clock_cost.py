"""What the bench's /clock (live.publish_clock) costs the nodes that run on it (use_sim_time).

    python benchmarks/sim_clock_cost.py [--rates 40 100 1000] [--seconds 15] [--no-record]

An evaluator process with use_sim_time and no residuals (its steady timers only); this process publishes
/clock as the bench does (contract.SIM_CLOCK, best effort depth 1) at each rate, alternated twice with no
/clock, and reads the evaluator's CPU from /proc over ``--seconds``. Then the CPU of one /clock publish to
the matched evaluator (100 000 publishes), what the bench pays per message. Rows: CPU at each rate against
the same run's without, as a ratio; the rate chosen for live.clock_hz is where that stays small.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import time

from live_pipeline import proc_sample

from results import record
from eha_fdd import contract
from eha_fdd.ros.run import node_command


def _evaluator(pub):
    proc = subprocess.Popen(node_command("evaluator", None, {"use_sim_time": True}), env=dict(os.environ))
    while pub.get_subscription_count() == 0:
        if proc.poll() is not None:
            raise SystemExit(f"the evaluator exited with status {proc.returncode}")
        time.sleep(0.05)
    time.sleep(2.0)   # start-up done
    return proc


def evaluator_cpu_pct(pub, msg, rate_hz: float | None, seconds: float) -> float:
    """CPU % of a core of an idle use_sim_time evaluator while /clock comes at ``rate_hz`` (None: none)."""
    proc = _evaluator(pub)
    try:
        cpu0, t0 = proc_sample(proc.pid)[0], time.monotonic()
        k, due = 0, t0
        while time.monotonic() - t0 < seconds:
            due += 1.0 / rate_hz if rate_hz else 0.1
            if rate_hz:
                k += 1
                msg.clock.sec, msg.clock.nanosec = divmod(17_000_000_000 + int(k * 1e9 / rate_hz), 1_000_000_000)
                pub.publish(msg)
            time.sleep(max(0.0, due - time.monotonic()))
        return 100.0 * (proc_sample(proc.pid)[0] - cpu0) / (time.monotonic() - t0)
    finally:
        proc.terminate()
        proc.wait()


def publish_cost_us(pub, msg, n: int = 100_000) -> float:
    proc = _evaluator(pub)
    try:
        t = time.process_time()
        for k in range(n):
            msg.clock.nanosec = k
            pub.publish(msg)
        return (time.process_time() - t) / n * 1e6
    finally:
        proc.terminate()
        proc.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[40.0, 100.0, 1000.0], help="/clock rates [Hz]")
    ap.add_argument("--seconds", type=float, default=15.0, help="measured span per run [s]")
    ap.add_argument("--no-record", action="store_true", help="print only, leave results.json alone")
    a = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rosgraph_msgs.msg import Clock

    from eha_fdd.ros.common import qos_profile

    rclpy.init()
    node = rclpy.create_node("sim_clock_cost")
    pub = node.create_publisher(Clock, contract.SIM_CLOCK.name, qos_profile(contract.SIM_CLOCK.qos))
    msg = Clock()
    try:
        for rate in a.rates:
            runs = {None: [], rate: []}
            for r in (None, rate, None, rate):
                runs[r].append(evaluator_cpu_pct(pub, msg, r, a.seconds))
            without, with_clock = min(runs[None]), min(runs[rate])
            load = os.getloadavg()[0]
            print(f"/clock {rate:g} Hz: idle use_sim_time evaluator {with_clock:.1f} % of a core, "
                  f"without /clock {without:.1f} % (best of 2 each; load avg {load:.1f})", flush=True)
            if not a.no_record:
                record("sim_clock_cost", f"idle use_sim_time evaluator, /clock at {rate:g} Hz", with_clock,
                       "% of a core", "-", f"no /clock: {without:.1f} %",
                       f"+{with_clock - without:.1f} points, load avg {load:.1f}")
        cost = publish_cost_us(pub, msg)
        print(f"one /clock publish to a matched reader: {cost:.1f} us of CPU", flush=True)
        if not a.no_record:
            record("sim_clock_cost", "one /clock publish (bench side)", cost, "us CPU", "-")
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
