"""Parameter files: ROS 2 layout, round trip, precedence, and every way a file can be wrong."""
from __future__ import annotations

import copy
import dataclasses
import re

import pytest
import yaml

from eha_fdd.core.params import DetectionParams, DetectorParams, EhaParams, LoadSimParams, ObserverParams
from eha_fdd.core.spec import ParameterError, flat_dict, iter_fields, to_dict
from eha_fdd.io.param_file import load_detector_params, section_matches


def write(tmp_path, doc, name="params.yaml"):
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return path


def ros_file(body: dict, node: str = "/**") -> dict:
    return {node: {"ros__parameters": body}}


def defaults_body() -> dict:
    return to_dict(DetectorParams())


def load(path) -> DetectorParams:
    det, extra = load_detector_params(path)
    assert extra == {}
    return det


def with_value(dotted: str, value) -> dict:
    body = defaults_body()
    node = body
    *parents, leaf = dotted.split(".")
    for p in parents:
        node = node[p]
    assert leaf in node, dotted  # the test must corrupt an existing parameter
    node[leaf] = value
    return ros_file(body)


# --- round trip and precedence -----------------------------------------------------
def test_defaults_round_trip_through_a_ros2_parameter_file(tmp_path):
    body = defaults_body()
    assert set(body) == {"eha", "observer", "detection", "service", "plausibility", "load_sim", "load_sim_observer"}
    path = write(tmp_path, ros_file(body))
    text = path.read_text()
    assert text.startswith("/**:\n  ros__parameters:\n")
    det = load(path)
    assert det == DetectorParams()
    # every leaf, value and type (an int window must come back an int, a float a float)
    got, want = flat_dict(det), flat_dict(DetectorParams())
    assert got.keys() == want.keys()
    for name in want:
        assert got[name] == want[name] and type(got[name]) is type(want[name]), name


def test_non_default_values_round_trip(tmp_path):
    p = DetectorParams(
        eha=EhaParams(mass_kg=12.5, leakage_m3_per_s_pa=1e-13),
        observer=ObserverParams(structure="thesis", disturbance_gain_per_s=1500.0),
        detection=DetectionParams(variance_window=321, error_threshold_m=1.5e-5))
    assert load(write(tmp_path, ros_file(to_dict(p)))) == p


def test_missing_keys_keep_defaults_and_no_file_means_defaults(tmp_path):
    det = load(write(tmp_path, ros_file({"eha": {"mass_kg": 10.0}})))
    assert det.eha.mass_kg == 10.0
    assert dataclasses.replace(det.eha, mass_kg=EhaParams().mass_kg) == EhaParams()
    assert det.observer == ObserverParams() and det.detection == DetectionParams()
    assert load_detector_params(None) == (DetectorParams(), {})


def test_node_section_overrides_wildcard_and_other_nodes_are_ignored(tmp_path):
    doc = {
        "/**": {"ros__parameters": {"eha": {"mass_kg": 10.0, "area_ratio": 0.5},
                                    "detection": {"variance_window": 100}}},
        "detector": {"ros__parameters": {"eha": {"mass_kg": 11.0},
                                         "detection": {"variance_window": 300}}},
        "some_other_node": {"ros__parameters": {"eha": {"mass_kg": 99.0}, "not_ours": 1}},
    }
    det = load(write(tmp_path, doc))
    assert det.eha.mass_kg == 11.0          # node section wins
    assert det.eha.area_ratio == 0.5        # deep merge: sibling keys of /** survive
    assert det.detection.variance_window == 300
    # the same with the fully qualified node name
    doc["/detector"] = doc.pop("detector")
    assert load(write(tmp_path, doc)).eha.mass_kg == 11.0


SECTION_KEYS = ("/**", "/**/detector", "/left/detector", "/left/*", "/*/detector", "detector", "left/detector",
                "/**/left/detector", "/*", "/**/*", "/detector", "/left/**", "/rig/left/detector", "/*/*",
                "/rig/**/detector", "/*/left/*", "/right/detector", "/**/evaluator")


def test_sections_apply_to_the_nodes_rclpy_gives_them_to(tmp_path, monkeypatch):
    """section_matches against rclpy itself: a parameter in a section of each name, read by a node of
    each namespace.
    """
    rclpy = pytest.importorskip("rclpy")
    from rclpy.node import Node

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for key in SECTION_KEYS:
        path = write(tmp_path, ros_file({"x": 1}, key))
        rclpy.init(args=["--ros-args", "--params-file", str(path)])
        try:
            for namespace in ("/", "/left", "/rig/left"):
                node = Node("detector", namespace=namespace)
                applied = node.declare_parameter("x", 0).value == 1
                assert section_matches(key, node.get_fully_qualified_name()) == applied, (key, namespace)
                node.destroy_node()
        finally:
            rclpy.shutdown()


def test_fully_qualified_sections_are_read_for_their_namespace_in_file_order(tmp_path):
    doc = {"/**": {"ros__parameters": {"eha": {"mass_kg": 10.0}}},
           "/left/detector": {"ros__parameters": {"eha": {"mass_kg": 11.0}}},
           "/**/detector": {"ros__parameters": {"eha": {"area_ratio": 0.5}}},
           "left": {"evaluator": {"ros__parameters": {"detection": {"variance_window": 300}}}},   # nested form
           "/right/detector": {"ros__parameters": {"eha": {"mass_kg": 12.0}}},
           "/**/bench": {"ros__parameters": {"eha": {"mass_kg": 13.0}}}}
    path = write(tmp_path, doc)
    left, _ = load_detector_params(path, namespace="/left", node_names=("detector", "evaluator"))
    assert (left.eha.mass_kg, left.eha.area_ratio, left.detection.variance_window) == (11.0, 0.5, 300)
    root = load(path)                            # the eha-fdd commands: the root namespace
    assert (root.eha.mass_kg, root.eha.area_ratio, root.detection.variance_window) == (13.0, 0.5, 200)
    doc["/left/detector"] = doc.pop("/left/detector")   # now after /**/bench: later sections win
    left, _ = load_detector_params(write(tmp_path, doc), namespace="/left", node_names=("detector", "bench"))
    assert left.eha.mass_kg == 11.0


@pytest.mark.parametrize("key", ["/left/detector", "/**/detector", "/left/*"])
def test_misspelt_parameter_in_a_fully_qualified_section_is_refused(tmp_path, key):
    path = write(tmp_path, ros_file({"eha": {"mass_kgs": 9.6}}, key))
    with pytest.raises(ParameterError, match=re.escape("unknown parameter 'eha.mass_kgs'")):
        load_detector_params(path, namespace="/left")
    if key == "/left/detector":   # another actuator's section is not this one's business
        assert load(path) == DetectorParams()


# --- errors: the message must name the parameter (or the file) -------------------------------
def assert_param_error(path, *names):
    with pytest.raises(ParameterError) as info:
        load_detector_params(path)
    msg = str(info.value)
    for name in names:
        assert name in msg, f"{name!r} not in {msg!r}"
    return msg


def test_unknown_keys_are_rejected(tmp_path):
    body = defaults_body()
    body["eha"]["mass_kgs"] = 9.6
    assert_param_error(write(tmp_path, ros_file(body)), "eha.mass_kgs")
    body = defaults_body()
    body["observers"] = {}
    assert_param_error(write(tmp_path, ros_file(body)), "observers")


@pytest.mark.parametrize("dotted, value", [
    ("eha.mass_kg", "9.6"),                       # string for a float
    ("eha.mass_kg", "heavy"),
    ("detection.variance_threshold_n2_per_s2", True),   # bool for a number
    ("detection.variance_window", True),
    ("detection.variance_window", 200.5),         # float for an int window
    ("detection.error_window", "200"),
    ("observer.structure", 1.0),                  # number for a string
    ("observer.structure", "luenberger"),         # not one of the choices
    ("observer.augmented_poles_re", -30.0),       # scalar for a list
    ("observer.augmented_poles_re", []),
    ("eha", 9.6),                                 # value for a section
])
def test_wrong_types_are_rejected(tmp_path, dotted, value):
    assert_param_error(write(tmp_path, with_value(dotted, value)), dotted)


def test_integral_float_for_an_int_window_is_rejected(tmp_path):
    """``variance_window: 200.0`` is a double in a ROS 2 parameter file; rclpy refuses a double
    for a parameter declared as an integer, so the loader must refuse it too, or a file that the
    pure-Python tools accept fails when the node starts. (Currently accepted: see report.)
    """
    assert_param_error(write(tmp_path, with_value("detection.variance_window", 200.0)),
                       "detection.variance_window")


@pytest.mark.parametrize("text, value", [("2e5", 2e5), ("1e-5", 1e-5), ("+3E4", 3e4)])
def test_exponent_without_dot_is_a_number_as_in_ros2(tmp_path, text, value):
    """ROS 2 (rcl_yaml_param_parser, get_value) types an unquoted scalar with strtod, so
    ``variance_threshold_n2_per_s2: 2e5`` is a double for the node. PyYAML's YAML 1.1 resolver
    needs a dot and reads it as the string '2e5', so the loader rejects a file the node accepts.
    (Currently fails: see report.) Quoted, it stays a string and must be rejected.
    """
    path = write(tmp_path, f"/**:\n  ros__parameters:\n    detection:\n"
                           f"      variance_threshold_n2_per_s2: {text}\n")
    assert load(path).detection.variance_threshold_n2_per_s2 == value
    quoted = write(tmp_path, f"/**:\n  ros__parameters:\n    detection:\n"
                             f"      variance_threshold_n2_per_s2: '{text}'\n", "quoted.yaml")
    assert_param_error(quoted, "detection.variance_threshold_n2_per_s2")


def test_list_elements_are_checked_one_by_one(tmp_path):
    poles = [-30.0, -400.0, "x", -100.0, -60.0]
    assert_param_error(write(tmp_path, with_value("observer.augmented_poles_re", poles)),
                       "observer.augmented_poles_re[2]")


@pytest.mark.parametrize("dotted, value", [
    ("detection.variance_window", -5),            # negative window
    ("detection.variance_window", 1),             # a variance needs 2 values
    ("detection.error_window", 0),
    ("detection.variance_threshold_n2_per_s2", 0.0),   # zero threshold
    ("detection.error_threshold_m", 0.0),
    ("detection.error_threshold_m", -1e-5),
    ("eha.mass_kg", 0.0),
    ("eha.area_ratio", 1.5),
    ("eha.viscous_friction_n_s_per_m", float("nan")),
    ("detection.sample_time_s", float("inf")),
    ("observer.disturbance_gain_per_s", 0.0),
])
def test_out_of_range_values_are_rejected(tmp_path, dotted, value):
    assert_param_error(write(tmp_path, with_value(dotted, value)), dotted)


@pytest.mark.parametrize("dotted", ["observer.augmented_poles_re", "observer.state_poles_re"])
@pytest.mark.parametrize("real_part", [5.0, 0.0])
def test_observer_pole_real_part_must_be_negative(tmp_path, dotted, real_part):
    """A pole at or right of the imaginary axis is no observer. The field declares
    ``high=0.0, low_open=True``, but ``low_open`` only opens the *lower* bound, so 0.0 passes
    the file check today (the 0.0 case fails: see report).
    """
    n = 5 if "augmented" in dotted else 4
    poles = [-30.0] * n
    poles[0] = real_part
    assert_param_error(write(tmp_path, with_value(dotted, poles)), f"{dotted}[0]")


@pytest.mark.parametrize("text", [
    "/**:\n  ros__parameters:\n    eha: {mass_kg: 9.6\n",        # unclosed flow mapping
    "/**:\n  ros__parameters:\n    eha:\n  mass_kg: [1, 2\n",
    "\t/**: x\n",                                                     # tab indentation
])
def test_malformed_yaml_names_the_file(tmp_path, text):
    path = write(tmp_path, text, "broken.yaml")
    msg = assert_param_error(path, str(path))
    assert "broken.yaml" in msg


@pytest.mark.parametrize("text", ["", "- just\n- a list\n", "42\n"])
def test_document_that_is_not_a_node_mapping_names_the_file(tmp_path, text):
    path = write(tmp_path, text, "odd.yaml")
    assert_param_error(path, str(path))


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nope" / "params.yaml"
    msg = assert_param_error(path, str(path))
    assert "not found" in msg


@pytest.mark.parametrize("node", ["/**", "detector"])
@pytest.mark.parametrize("section", [
    {"eha": {"mass_kg": 9.6}},                      # parameters without ros__parameters
    {"ros_parameters": {"eha": {"mass_kg": 9.6}}},  # misspelt
    {"ros__parameters": [1, 2]},                    # not a mapping
    "ros__parameters",
])
def test_section_without_ros_parameters_names_file_and_section(tmp_path, node, section):
    path = write(tmp_path, {node: section})
    assert_param_error(path, str(path), node)


def test_error_does_not_depend_on_other_valid_sections(tmp_path):
    doc = ros_file(defaults_body())
    doc["detector"] = {"ros__parameters": {"detection": {"error_window": -1}}}
    assert_param_error(write(tmp_path, copy.deepcopy(doc)), "detection.error_window")


# --- metadata -------------------------------------------------------------------------
def test_every_leaf_parameter_documents_unit_source_and_description():
    leaves = list(iter_fields(DetectorParams)) + list(iter_fields(LoadSimParams, "load_sim."))
    assert len(list(iter_fields(DetectorParams))) == len(flat_dict(DetectorParams())) >= 20
    for name, f, _ in leaves:
        for key in ("unit", "source", "description"):
            value = f.metadata.get(key)
            assert isinstance(value, str) and value.strip(), f"{name}: empty {key}"
    # class and instance iteration agree on names and defaults
    by_class = {n: v for n, _, v in iter_fields(DetectorParams)}
    assert by_class == flat_dict(DetectorParams())


def test_every_default_passes_its_own_bounds():
    """The defaults must satisfy the constraints they declare (what a file is checked against)."""
    from eha_fdd.core.spec import check_value
    for name, f, value in iter_fields(DetectorParams):
        assert check_value(name, f, value) == value, name


def test_dotted_names_are_the_ros_parameter_names():
    names = list(flat_dict(DetectorParams()))
    assert "eha.mass_kg" in names and "detection.variance_window" in names
    sections = "eha|observer|detection|service|plausibility|load_sim|load_sim_observer"
    assert all(re.fullmatch(rf"({sections})\.[a-z0-9_]+", n) for n in names)


# --- rclpy's own parameters: qos_overrides (QoSOverridingOptions) and use_sim_time ---------------
def test_qos_overrides_and_use_sim_time_are_accepted(tmp_path):
    body = defaults_body()
    body["use_sim_time"] = False
    body["qos_overrides"] = {"/eha/position": {"subscription": {"reliability": "reliable", "depth": 50,
                                                                "history": "keep_last", "durability": "volatile"}},
                             "/left/eha_fdd/disturbance": {"publisher": {"reliability": "best_effort"}}}
    assert load(write(tmp_path, ros_file(body))) == DetectorParams()


@pytest.mark.parametrize("extra, names", [
    ({"use_sim_time": "yes"}, ["use_sim_time"]),
    ({"qos_overrides": {"/eha/positon": {"subscription": {"depth": 5}}}}, ["qos_overrides./eha/positon"]),
    ({"qos_overrides": {"eha/position": {"subscription": {"depth": 5}}}}, ["qos_overrides.eha/position"]),
    ({"qos_overrides": {"/eha/position": {"subscriber": {"depth": 5}}}}, ["/eha/position.subscriber"]),
    ({"qos_overrides": {"/eha/position": {"subscription": {"reliablity": "reliable"}}}}, ["reliablity"]),
    ({"qos_overrides": {"/eha/position": {"subscription": {"reliability": "best-effort"}}}},
     ["subscription.reliability", "best_effort"]),
    ({"qos_overrides": {"/eha/position": {"subscription": {"depth": -1}}}}, ["subscription.depth"]),
    ({"qos_overrides": {"/eha/position": {"subscription": {"depth": True}}}}, ["subscription.depth"]),
    ({"qos_overrides": {"/eha/position": "reliable"}}, ["qos_overrides./eha/position"]),
])
def test_malformed_qos_overrides_and_use_sim_time_are_rejected(tmp_path, extra, names):
    body = {**defaults_body(), **extra}
    assert_param_error(write(tmp_path, ros_file(body)), *names)
