"""One actuator's eha_fdd processes, the ones ``eha-fdd run`` starts (eha_fdd.ros.run.PROCESSES).

    ros2 launch eha_fdd eha_fdd.launch.py [namespace:=/left] [params_file:=FILE.yaml]
        [use_sim_time:=false] [bench:=true] [foxglove:=false]

bench:=false for a real rig (it publishes the contract inputs itself); foxglove:=true adds the
Foxglove bridge on ws://127.0.0.1:8765. The bench waits for the detector's subscriptions before its
first sample (live.wait_for_subscribers_s), so all can start at once. use_sim_time:=true puts every
node on /clock, which the bench then publishes (live.publish_clock).

The detector, evaluator and bench are lifecycle nodes (launch_ros LifecycleNode): they configure and
activate themselves (service.autostart, default true); with service.autostart: false in the
parameter file they wait in unconfigured for a lifecycle manager or ``ros2 lifecycle set``.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

from eha_fdd.ros.run import PROCESSES, time_overrides


def _ros_arguments(process):
    """What ``eha_fdd.ros.run.node_command`` gives ``process`` after --ros-args (but the namespace,
    which launch_ros adds itself), as substitutions.
    """
    arguments = ["--params-file", LaunchConfiguration("params_file")] if process.parameters else []
    for name, value in time_overrides(process, LaunchConfiguration("use_sim_time")).items():
        arguments += ["-p", [f"{name}:=", value]]
    return arguments


def generate_launch_description():
    share = get_package_share_directory("eha_fdd")
    arguments = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the actuator's nodes"),
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "eha_fdd.yaml"),
                              description="ROS 2 parameter file of the detector, evaluator and bench"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="nodes on the /clock time (the bench publishes it)"),
    ]
    arguments += [DeclareLaunchArgument(p.switch, default_value=str(p.default_on).lower(),
                                        description=f"start the {p.executable} process")
                  for p in PROCESSES if p.switch is not None]
    nodes = []
    for p in PROCESSES:
        common = dict(package="eha_fdd", executable=p.executable, namespace=LaunchConfiguration("namespace"),
                      ros_arguments=_ros_arguments(p), output="screen",
                      condition=IfCondition(LaunchConfiguration(p.switch)) if p.switch else None)
        # LifecycleNode needs the node's name: its change_state service and transition events are named by it
        nodes.append(LifecycleNode(name=p.executable, **common) if p.managed else Node(**common))
    return LaunchDescription(arguments + nodes)
