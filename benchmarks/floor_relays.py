"""The floor of the live pipeline: two minimal rclpy relays in the detector's and evaluator's places.

    python benchmarks/floor_relays.py pair [--best-effort]     # the four inputs -> eha_fdd/disturbance
    python benchmarks/floor_relays.py flag --jam-stamp-ns NS   # eha_fdd/disturbance -> eha_fdd/jam

``pair`` subscribes to the four input topics (typed JointState, EventsExecutor, ``spin_once`` loop),
pairs them by stamp in a dict and publishes one WrenchStamped per complete sample; ``flag`` subscribes
to that and publishes a latched Bool (true) when the sample stamped ``--jam-stamp-ns`` arrives. No
model, no checks: what any rclpy node of this topology costs at 1 kHz, for benchmarks/live_pipeline.py
to measure the project beside in the same run (issue 18).
"""
from __future__ import annotations

import argparse
import signal

import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.experimental import EventsExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from eha_fdd import contract
from eha_fdd.ros.common import LATCHED_QOS, SENSOR_QOS


def pair(node, best_effort: bool) -> None:
    pub = node.create_publisher(WrenchStamped, contract.DISTURBANCE.name, SENSOR_QOS)
    pending: dict[tuple[int, int], list] = {}

    def part(index: int):
        def on_message(msg: JointState) -> None:
            key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            parts = pending.setdefault(key, [None] * 4)
            parts[index] = msg
            if None not in parts:
                del pending[key]
                out = WrenchStamped()
                out.header = msg.header
                out.wrench.force.x = parts[1].position[0]
                pub.publish(out)
        return on_message

    qos = qos_profile_sensor_data if best_effort else SENSOR_QOS
    for index, topic in enumerate(contract.INPUTS):
        node.create_subscription(JointState, topic.name, part(index), qos)


def flag(node, jam_stamp_ns: int) -> None:
    pub = node.create_publisher(Bool, contract.JAM.name, LATCHED_QOS)
    pub.publish(Bool(data=False))

    def on_message(msg: WrenchStamped) -> None:
        if msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == jam_stamp_ns:
            pub.publish(Bool(data=True))

    node.create_subscription(WrenchStamped, contract.DISTURBANCE.name, on_message, SENSOR_QOS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("role", choices=("pair", "flag"))
    ap.add_argument("--best-effort", action="store_true", help="pair: subscribe best effort (sensor data QoS)")
    ap.add_argument("--jam-stamp-ns", type=int, default=-1)
    a = ap.parse_args()
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node(f"floor_{a.role}")
    if a.role == "pair":
        pair(node, a.best_effort)
    else:
        flag(node, a.jam_stamp_ns)
    executor = EventsExecutor()
    executor.add_node(node)
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
