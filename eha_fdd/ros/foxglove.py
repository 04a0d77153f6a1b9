"""Live view in Foxglove: a node that forwards the contract inputs, the detector's estimates and
indicators, the jam flag and the diagnostics to a Foxglove WebSocket server on 127.0.0.1 (the
``foxglove-sdk`` package), as the CDR bytes it receives with their ROS 2 schemas, so the channels
have the topic names and message paths of a recording and ``config/foxglove_layout.json`` shows
both. ``eha-fdd run --foxglove [PORT]`` starts it; alone: ``python -m eha_fdd.ros.foxglove --port P``.
"""
from __future__ import annotations

import argparse
import sys

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from .. import contract
from ..core.spec import ParameterError
from ..io.recordings import _typestore
from .common import available, qos_profile, run_node, with_interfaces
from .record_play import message_class

DEFAULT_PORT = 8765   # Foxglove's default WebSocket port
# resolved relative to the node's namespace, like the detector's own topics
# a viewer may fall behind: best effort, so a slow one costs the publishers no resends
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)


class FoxgloveBridge(Node):
    def __init__(self, port: int):
        super().__init__("eha_fdd_foxglove")
        import foxglove

        try:
            self.server = foxglove.start_server(name="eha_fdd", host="127.0.0.1", port=port)
        except Exception as exc:  # the SDK raises its own error types for a port in use
            raise ParameterError(f"--foxglove port {port}: cannot serve ({exc})") from None
        store = with_interfaces(_typestore())
        self.channels = {}
        for topic in filter(lambda t: available(t.msgtype), contract.ALL):
            name = self.resolve_topic_name(topic.name)
            schema = foxglove.Schema(name=topic.msgtype, encoding="ros2msg",
                                     data=store.generate_msgdef(topic.msgtype, ros_version=2)[0].encode())
            channel = foxglove.Channel(name, message_encoding="cdr", schema=schema)
            self.channels[name] = channel
            self.create_subscription(message_class(topic.msgtype), topic.name, self._forward(channel),
                                     qos_profile(topic.qos) if topic.qos.transient_local else VIEW_QOS, raw=True)
        self.get_logger().info(f"Foxglove: ws://127.0.0.1:{self.server.port} ({len(self.channels)} channels)")

    def _forward(self, channel):
        clock = self.get_clock()

        def on_message(raw: bytes) -> None:
            channel.log(raw, log_time=clock.now().nanoseconds)
        return on_message

    def destroy_node(self):
        self.server.stop()
        return super().destroy_node()


def main(args=None) -> int:
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(prog="foxglove_live", description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT})")
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    return run_node(lambda: FoxgloveBridge(opts.port), argv)


if __name__ == "__main__":
    raise SystemExit(main())
