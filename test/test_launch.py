"""launch/eha_fdd.launch.py starts the processes of eha_fdd.ros.run.PROCESSES, as eha-fdd run does.

launch and launch_ros are not installable here (no wheels): the launch file runs against minimal
stand-ins that take launch_ros's argument names (a misspelt one raises TypeError; LifecycleNode
requires name and namespace, as launch_ros's does) and record what it asks for. What that cannot
show (launch_ros resolving the package, the processes coming up under ``ros2 launch``, the lifecycle
events) is listed in the README; test_packaging.py shows the file is installed.
"""
import importlib.util
import sys
import types
from pathlib import Path

import pytest

from eha_fdd import contract
from eha_fdd.ros.run import PROCESSES, node_command, time_overrides

LAUNCH_FILE = Path(__file__).resolve().parents[1] / "launch" / "eha_fdd.launch.py"
SHARE = "/opt/eha_ws/install/eha_fdd/share/eha_fdd"


class LaunchConfiguration:
    def __init__(self, variable_name, default=None):
        self.name = variable_name


class DeclareLaunchArgument:
    def __init__(self, name, *, default_value=None, description=None, choices=None):
        self.name, self.default_value = name, default_value


class IfCondition:
    def __init__(self, predicate_expression):
        self.predicate = predicate_expression


class Node:
    def __init__(self, *, executable, package=None, name=None, namespace=None, exec_name=None, parameters=None,
                 remappings=None, ros_arguments=None, arguments=None, condition=None, output="log"):
        self.package, self.executable, self.namespace, self.name = package, executable, namespace, name
        self.ros_arguments, self.arguments, self.parameters = ros_arguments, arguments, parameters
        self.condition = condition


class LifecycleNode(Node):
    def __init__(self, *, name, namespace, **kwargs):
        super().__init__(name=name, namespace=namespace, **kwargs)


class LaunchDescription:
    def __init__(self, initial_entities=None):
        self.entities = list(initial_entities or [])


def _stand_ins():
    mods = {"launch": {"LaunchDescription": LaunchDescription}, "launch.actions": {"DeclareLaunchArgument":
            DeclareLaunchArgument}, "launch.conditions": {"IfCondition": IfCondition},
            "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration}, "launch_ros": {},
            "launch_ros.actions": {"Node": Node, "LifecycleNode": LifecycleNode}, "ament_index_python": {},
            "ament_index_python.packages": {"get_package_share_directory": lambda pkg: SHARE}}
    made = {}
    for name, attrs in mods.items():
        made[name] = types.ModuleType(name)
        made[name].__dict__.update(attrs)
    return made


@pytest.fixture
def description(monkeypatch):
    for name, module in _stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("eha_fdd_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


def _perform(value, config):
    """A substitution (or a list of them) as launch performs it, with the launch arguments ``config``."""
    if isinstance(value, LaunchConfiguration):
        return config[value.name]
    if isinstance(value, list):
        return "".join(_perform(v, config) for v in value)
    return value


def _started(description, given):
    """Each started process's (executable, lifecycle node or not, namespace, --ros-args as launch_ros builds
    them).
    """
    config = {e.name: e.default_value for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    config.update(given)
    started = []
    for node in (e for e in description.entities if isinstance(e, Node)):
        if node.condition is not None and _perform(node.condition.predicate, config) != "true":
            continue
        assert node.package == "eha_fdd" and not node.parameters and not node.arguments
        managed = isinstance(node, LifecycleNode)
        assert node.name == (node.executable if managed else None)   # a lifecycle node keeps its own name
        started.append((node.executable, managed, _perform(node.namespace, config),
                        [_perform(a, config) for a in node.ros_arguments]))
    return started


def test_launch_file_compiles():
    compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), "exec")


def test_launch_arguments(description):
    declared = {e.name: e.default_value for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    switches = {p.switch: str(p.default_on).lower() for p in PROCESSES if p.switch}
    assert declared == {"namespace": "", "params_file": f"{SHARE}/config/eha_fdd.yaml", "use_sim_time": "false",
                        **switches}
    assert set(switches) == {"bench", "foxglove"}


@pytest.mark.parametrize("given", [{}, {"namespace": "/left", "bench": "false", "foxglove": "true",
                                        "use_sim_time": "true", "params_file": "/tmp/mine.yaml"}])
def test_launch_starts_what_eha_fdd_run_starts(description, given):
    """Per table entry switched on: the same executable, as a LifecycleNode where it is one, and the same
    --ros-args as node_command (use_sim_time on each node, and /clock from the bench).
    """
    config = {"namespace": "", "params_file": f"{SHARE}/config/eha_fdd.yaml", "use_sim_time": "false",
              "bench": "true", "foxglove": "false", **given}
    want = []
    for p in PROCESSES:
        if p.switch is None or config[p.switch] == "true":
            cmd = node_command(p.executable, config["params_file"], time_overrides(p, config["use_sim_time"]))
            want.append((p.executable, p.managed, config["namespace"], cmd[cmd.index("--ros-args") + 1:]))
    assert _started(description, given) == want
    assert {p.executable for p in PROCESSES if p.managed} == set(contract.NODES)
    assert [p.executable for p in PROCESSES if p.clock] == ["bench"]
