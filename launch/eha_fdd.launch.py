"""One actuator's eha_fdd processes, the ones ``eha-fdd run`` starts (eha_fdd.ros.run.PROCESSES).

    ros2 launch eha_fdd eha_fdd.launch.py [namespace:=/left] [params_file:=FILE.yaml]
        [use_sim_time:=false] [bench:=true] [foxglove:=false]

bench:=false for a real rig (it publishes the contract inputs itself); foxglove:=true adds the
Foxglove bridge on ws://127.0.0.1:8765. The bench waits for the detector's subscriptions before its
first sample (live.wait_for_subscribers_s), so all can start at once.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from eha_fdd.ros.run import PROCESSES


def generate_launch_description():
    share = get_package_share_directory("eha_fdd")
    arguments = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the actuator's nodes"),
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "eha_fdd.yaml"),
                              description="ROS 2 parameter file of the detector, evaluator and bench"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="nodes on the /clock time"),
    ]
    arguments += [DeclareLaunchArgument(p.switch, default_value=str(p.default_on).lower(),
                                        description=f"start the {p.executable} process")
                  for p in PROCESSES if p.switch is not None]
    # use_sim_time as a -p override: a params file holds only the project's own parameters
    nodes = [Node(package="eha_fdd", executable=p.executable, namespace=LaunchConfiguration("namespace"),
                  ros_arguments=(["--params-file", LaunchConfiguration("params_file")] if p.parameters else [])
                  + ["-p", ["use_sim_time:=", LaunchConfiguration("use_sim_time")]],
                  condition=IfCondition(LaunchConfiguration(p.switch)) if p.switch else None,
                  output="screen")
             for p in PROCESSES]
    return LaunchDescription(arguments + nodes)
