"""package.xml declares a rosdep key for everything eha_fdd imports (parsed with catkin_pkg)."""
import ast
import sys
from pathlib import Path

from catkin_pkg.package import parse_package

from eha_fdd import contract

REPO = Path(__file__).resolve().parents[1]
# import name -> rosdep key (rosdistro: rosdep/python.yaml; pip-type keys where Debian has no package)
KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml", "tqdm": "python3-tqdm",
        "distributed": "python3-distributed", "dask": "python3-distributed",   # distributed pulls in dask
        "control": "python-control-pip", "rosbags": "python3-rosbags-pip", "matplotlib": "python3-matplotlib",
        "catkin_pkg": "python3-catkin-pkg", "hypothesis": "python3-hypothesis", "pytest": "python3-pytest",
        "websockets": "python3-websockets", "mcap": "mcap-ros2-support", "mcap_ros2": "mcap-ros2-support",
        "ament_flake8": "ament_flake8", "ament_pep257": "ament_pep257"}
# ROS 2 packages: the import name is the package name, which is the key
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "std_msgs", "sensor_msgs", "geometry_msgs", "diagnostic_msgs",
                "std_srvs", "rosidl_runtime_py", "lifecycle_msgs", "rosgraph_msgs",
                "eha_fdd_interfaces"}
# imported only inside the feature that needs it: declared with the EHA_FDD_EXTRAS condition
OPTIONAL = {"python3-matplotlib", "rosidl_runtime_py", "python3-distributed"}
NO_ROSDEP_KEY = {"foxglove": "foxglove-sdk"}   # named in package.xml's comment instead
# the test tree's own modules, the colcon build it drives, and the local helpers it imports
TEST_LOCAL = {"conftest", "eha_fdd", "results", "synthetic_bag", "test_cli", "test_recordings"}


def _package():
    pkg = parse_package(REPO / "package.xml")
    pkg.evaluate_conditions({})                       # rosdep's view without EHA_FDD_EXTRAS
    extras = parse_package(REPO / "package.xml")
    extras.evaluate_conditions({"EHA_FDD_EXTRAS": "1"})
    return pkg, extras


def _imports(tree: Path) -> dict[str, str]:
    """Top-level module of every absolute import under ``tree`` (functions' included) -> a file."""
    found = {}
    for path in sorted(tree.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], str(path.relative_to(REPO)))
    return {m: f for m, f in found.items() if m not in sys.stdlib_module_names and m != "__future__"}


def _key(module: str) -> str:
    return module if module in ROS_PACKAGES else KEYS[module]


def test_package_xml_is_valid_format3():
    pkg, _ = _package()
    pkg.validate()
    assert pkg.package_format == 3 and pkg.name == "eha_fdd"
    assert pkg.licenses == ["Apache-2.0"]
    head = (REPO / "LICENSE").read_text().split()[:4]
    assert head == ["Apache", "License", "Version", "2.0,"], "LICENSE is not the Apache-2.0 text"
    assert pkg.get_build_type() == "ament_python"


def test_every_import_of_the_package_has_its_rosdep_key():
    pkg, extras = _package()
    required = {d.name for d in pkg.exec_depends if d.evaluated_condition}
    optional = {d.name for d in extras.exec_depends if d.evaluated_condition} - required
    imports = _imports(REPO / "eha_fdd")
    unknown = {m: f for m, f in imports.items() if m not in KEYS and m not in ROS_PACKAGES and m not in NO_ROSDEP_KEY}
    assert not unknown, f"imports without a known rosdep key (add them to KEYS and package.xml): {unknown}"
    keyed = {m: _key(m) for m in imports if m not in NO_ROSDEP_KEY}
    missing = {m: k for m, k in keyed.items() if k not in required | optional}
    assert not missing, f"exec_depend missing for {missing}"
    assert {k for k in keyed.values() if k in optional} == OPTIONAL, "optional extras moved"
    assert optional == OPTIONAL
    unused = required - set(keyed.values()) - {t.msgtype.split("/")[0] for t in contract.ALL}
    assert not unused, f"exec_depend nothing imports: {unused}"
    text = (REPO / "package.xml").read_text()
    for module, pip_name in NO_ROSDEP_KEY.items():
        assert module in imports and pip_name in text


def test_contract_message_packages_are_exec_depends():
    """The nodes import message modules by name from the contract (record, play, Foxglove)."""
    pkg, _ = _package()
    required = {d.name for d in pkg.exec_depends if d.evaluated_condition}
    packages = {t.msgtype.split("/")[0] for t in contract.ALL}
    assert packages - required == set()


def test_every_test_import_has_its_rosdep_key():
    pkg, extras = _package()
    declared = {d.name for d in pkg.exec_depends + pkg.test_depends if d.evaluated_condition}
    imports = _imports(REPO / "test")
    imports.pop("colcon", None)     # test_packaging runs the colcon command, never imports it
    modules = {m: f for m, f in imports.items() if m not in TEST_LOCAL and m not in NO_ROSDEP_KEY}
    missing = {m: f for m, f in modules.items() if m not in KEYS and m not in ROS_PACKAGES or _key(m) not in declared}
    assert not missing, f"test imports without a test_depend: {missing}"
    assert "python3-colcon-common-extensions" in declared


def test_the_message_package_declares_what_its_messages_use():
    """interfaces/eha_fdd_interfaces: an ament_cmake rosidl package (rosidl_interface_packages, which
    ``ros2 interface`` and the type-support lookup rely on), versioned and licensed as eha_fdd, depending on
    exactly the message packages its fields name.
    """
    root = REPO / "interfaces" / "eha_fdd_interfaces"
    pkg, (eha_fdd, _) = parse_package(root / "package.xml"), _package()
    pkg.validate()
    assert (pkg.name, pkg.get_build_type()) == ("eha_fdd_interfaces", "ament_cmake")
    assert (pkg.version, pkg.licenses) == (eha_fdd.version, eha_fdd.licenses)
    assert [g.name for g in pkg.member_of_groups] == ["rosidl_interface_packages"]
    assert {d.name for d in pkg.buildtool_depends} == {"ament_cmake", "rosidl_default_generators"}
    assert "rosidl_default_runtime" in {d.name for d in pkg.exec_depends}
    used = {line.split()[0].split("/")[0] for path in (root / "msg").glob("*.msg")
            for line in path.read_text().splitlines() if "/" in line.split("#")[0]}
    assert {d.name for d in pkg.build_depends} == {d.name for d in pkg.exec_depends} - {"rosidl_default_runtime"} \
        == used == {"builtin_interfaces", "std_msgs"}
    assert contract.JAM_STATUS.msgtype.split("/")[0] == pkg.name
