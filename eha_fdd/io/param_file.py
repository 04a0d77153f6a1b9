"""The project's parameter file: one ROS 2 YAML for the detector, evaluator and bench nodes.

Read as ROS 2 reads it (``node_name: ros__parameters:``, fully qualified and wildcard section names
matched against the node's namespace, YAML numbers typed as rclpy types them) into the dataclass trees
of ``core.params`` and ``bench.params``, with one-line errors naming the file or the parameter.
``config/eha_fdd.yaml`` is generated from the declarations (units and sources as comments) by
``eha-fdd params --write``; a test keeps it in sync.
"""
from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path

from .. import contract
from ..bench.params import BenchParams, LiveBenchParams, ScenarioParams
from ..core.params import DetectorParams
from ..core.spec import ParameterError, iter_fields, split_sections

SECTIONS = {"bench": BenchParams, "scenario": ScenarioParams, "live": LiveBenchParams}


@functools.cache
def _ros_yaml_loader():
    """A PyYAML safe loader reading 2e5 (no decimal point) as ROS 2's parser (strtod) does, a
    double, not as YAML 1.1's string; PyYAML imported only to read a file (~30 ms of start-up).
    """
    import yaml

    class RosYamlLoader(yaml.SafeLoader):
        pass

    RosYamlLoader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"))
    return RosYamlLoader


def section_matches(key: str, fqn: str) -> bool:
    """Whether parameter-file section ``key`` applies to the node of fully qualified name ``fqn``, as rclpy
    matches them: a name without a leading ``/`` is absolute all the same, ``*`` stands for one name and
    ``**`` for any number of them (``/**``, ``/**/detector``, ``/left/*``).
    """
    pattern = "".join("(?:/[^/]+)*" if token == "**" else "/[^/]+" if token == "*" else "/" + re.escape(token)
                      for token in key.strip("/").split("/"))
    return re.fullmatch(pattern, fqn) is not None


def _node_sections(doc: dict, path: Path, prefix: str = ""):
    """(section name, its ros__parameters) in file order; ``left: detector: ros__parameters:`` (a
    namespace level around node names, as rcl reads it) is ``/left/detector``.
    """
    for key, section in doc.items():
        name = f"{prefix}/{str(key).strip('/')}"
        if isinstance(section, dict) and "ros__parameters" not in section and section:
            yield from _node_sections(section, path, name)
        elif isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            yield name, section["ros__parameters"]
        else:
            raise ParameterError(f"parameter file '{path}': section '{name}' has no 'ros__parameters' mapping")


def read_parameter_file(path: str | Path, node_names: tuple[str, ...], namespace: str = "/") -> dict:
    """The merged ``ros__parameters`` of the sections that apply to any of ``node_names`` in
    ``namespace`` (``section_matches``), in file order, a later one overriding an earlier one as in rclpy.

    Sections for other nodes are ignored, as ROS 2 does. Raises ParameterError with
    the file name on anything malformed.
    """
    import yaml

    path = Path(path)
    try:
        doc = yaml.load(path.read_text(), Loader=_ros_yaml_loader())
    except FileNotFoundError:
        raise ParameterError(f"parameter file '{path}': not found") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError(f"parameter file '{path}': unreadable ({first})") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"parameter file '{path}': expected 'node_name: ros__parameters: ...'")
    fqns = [f"/{namespace.strip('/')}/{name}".replace("//", "/") for name in node_names]
    merged: dict = {}
    for key, params in _node_sections(doc, path):
        if any(section_matches(key, fqn) for fqn in fqns):
            _deep_merge(merged, params)
    return merged


def _deep_merge(into: dict, new: dict) -> None:
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _deep_merge(into[key], value)
        else:
            into[key] = value


# rclpy's own parameters a file may set for the nodes: qos_overrides (QoSOverridingOptions, the
# policies the nodes declare: ros.common.QOS_OVERRIDES) and use_sim_time
QOS_POLICIES = {"reliability": ("reliable", "best_effort", "system_default"),
                "history": ("keep_last", "keep_all", "system_default"),
                "durability": ("volatile", "transient_local", "system_default"),
                "depth": None}
QOS_SIDES = ("publisher", "subscription")


def check_ros_parameters(raw: dict) -> None:
    """``qos_overrides: /topic: publisher|subscription: {policy: value}`` and ``use_sim_time``
    checked in shape and value, then taken out of ``raw`` (rclpy applies them, not the dataclasses).
    A topic is absolute and ends in a contract topic (any namespace before it).
    """
    if "use_sim_time" in raw:
        if not isinstance(raw.pop("use_sim_time"), bool):
            raise ParameterError("parameter 'use_sim_time': expected true or false")
    overrides = raw.pop("qos_overrides", {})
    if not isinstance(overrides, dict):
        raise ParameterError("parameter 'qos_overrides': expected '/topic: publisher|subscription: {policy: value}'")
    known = [t.path for t in contract.ALL]
    for topic, sides in overrides.items():
        where = f"qos_overrides.{topic}"
        if not (isinstance(topic, str) and topic.startswith("/") and any(topic.endswith(k) for k in known)):
            raise ParameterError(f"parameter '{where}': not a topic of the contract (absolute, e.g. "
                                 f"/eha/position or /left/eha/position)")
        if not isinstance(sides, dict) or not sides:
            raise ParameterError(f"parameter '{where}': expected 'publisher:' or 'subscription:'")
        for side, policies in sides.items():
            if side not in QOS_SIDES:
                raise ParameterError(f"parameter '{where}.{side}': expected publisher or subscription")
            if not isinstance(policies, dict):
                raise ParameterError(f"parameter '{where}.{side}': expected a mapping of QoS policies")
            for policy, value in policies.items():
                name = f"{where}.{side}.{policy}"
                if policy not in QOS_POLICIES:
                    raise ParameterError(f"parameter '{name}': unknown QoS policy (one of {', '.join(QOS_POLICIES)})")
                choices = QOS_POLICIES[policy]
                if choices is None and not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
                    raise ParameterError(f"parameter '{name}': expected an integer >= 0, got {value!r}")
                if choices is not None and value not in choices:
                    raise ParameterError(f"parameter '{name}': expected one of {', '.join(choices)}, got {value!r}")


def load_detector_params(path: str | Path | None = None, extra_sections: dict[str, type] | None = None,
                         namespace: str = "/", node_names: tuple[str, ...] = contract.NODES):
    """The DetectorParams of a parameter file (defaults when ``path`` is None), from the sections for
    ``node_names`` in ``namespace`` (the ``eha-fdd`` commands: the project's nodes in the root one).

    ``extra_sections`` names further top-level sections the file may hold (e.g. the
    bench's), which are returned alongside: ``(DetectorParams, {section: obj})``.
    """
    own = {f.name: f.default_factory for f in dataclasses.fields(DetectorParams)}
    raw = read_parameter_file(path, node_names, namespace) if path else {}
    check_ros_parameters(raw)
    parts = split_sections(raw, {**own, **(extra_sections or {})})
    return DetectorParams(**{k: parts.pop(k) for k in own}), parts


def load(path: str | Path | None, namespace: str = "/",
         node_names: tuple[str, ...] = contract.NODES) -> tuple[DetectorParams, BenchParams]:
    """Detector and bench parameters from one parameter file (defaults for None)."""
    det, extra = load_detector_params(path, SECTIONS, namespace, node_names)
    return det, extra["bench"]


def _sections(det: DetectorParams, bench: BenchParams) -> list[tuple[str, object, str]]:
    """(top-level key, parameters, one-line meaning) of every section, in file order."""
    parts = [(f.name, getattr(det, f.name), _doc(getattr(det, f.name))) for f in dataclasses.fields(det)]
    parts.append(("bench", bench, "the simulated rig (bench node, simulate/table commands)"))
    return parts + [(name, obj, _doc(obj)) for name, obj in (("scenario", ScenarioParams()),
                                                             ("live", LiveBenchParams()))]


def _doc(obj) -> str:
    return (type(obj).__doc__ or "").strip().splitlines()[0]


def _value_text(value) -> str:
    import yaml

    text = yaml.safe_dump(value, default_flow_style=True, width=1000).strip()
    return text[:-3].strip() if text.endswith("...") else text


def _emit(obj, indent: int) -> list[str]:
    lines = []
    pad = " " * indent
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            lines.append(f"{pad}{f.name}:  # {_doc(value)}")
            lines.extend(_emit(value, indent + 2))
            continue
        meta = f.metadata
        lines.append(f"{pad}{f.name}: {_value_text(value)}  # [{meta['unit']}] {meta['description']}; "
                     f"{meta['source']}")
    return lines


def render(det: DetectorParams | None = None, bench: BenchParams | None = None) -> str:
    """The parameter file text for the given (default) parameters."""
    det, bench = det or DetectorParams(), bench or BenchParams()
    head = ["# eha_fdd parameters (ROS 2 parameter file). Generated by `eha-fdd params --write`;",
            "# every value: [unit] meaning; source (thesis table/equation, or why it was chosen).",
            "/**:", "  ros__parameters:"]
    body = []
    for name, obj, doc in _sections(det, bench):
        body.append(f"    {name}:  # {doc}")
        body.extend(_emit(obj, 6))
    return "\n".join(head + body) + "\n"


ROS_TYPES = {"float": "double", "int": "integer", "bool": "bool", "str": "string", "list": "double[]"}


def _range_text(meta: dict) -> str:
    if meta.get("choices"):
        return " \\| ".join(f"`{c}`" for c in meta["choices"])
    low, high = meta.get("low"), meta.get("high")
    if low is None and high is None:
        return ""
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    opening = "(" if meta.get("low_open") or low is None else "["
    closing = ")" if meta.get("high_open") or high is None else "]"
    return f"{opening}{lo}, {hi}{closing}"


def render_markdown(det: DetectorParams | None = None, bench: BenchParams | None = None) -> str:
    """The parameter reference (docs/parameters.md): one table per section, from the declarations."""
    det, bench = det or DetectorParams(), bench or BenchParams()
    lines = ["# eha_fdd parameters", "",
             "Generated from the declarations (`eha_fdd/core/params.py`, `eha_fdd/bench/params.py`) by",
             "`eha-fdd params --markdown docs/parameters.md`; `test/test_cli.py` fails when it is stale.",
             "Names are the ROS 2 parameter names (and the keys of `config/eha_fdd.yaml`); ranges: `[` `]`",
             "inclusive, `(` `)` exclusive, for lists every element. *Run time*: the nodes that apply a",
             "change while running (`ros2 param set`); anywhere else a change is refused until a restart.", ""]
    for section, obj, doc in _sections(det, bench):
        lines += [f"## `{section}` — {doc}", "",
                  "| parameter | type | default | range | unit | run time | source | description |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, f, value in iter_fields(obj, section + "."):
            m = f.metadata
            cells = (f"`{name}`", ROS_TYPES[f.type if isinstance(f.type, str) else f.type.__name__],
                     f"`{_value_text(value)}`", _range_text(m), m["unit"], ", ".join(m["mutable"]) or "no",
                     m["source"], m["description"])
            lines.append("| " + " | ".join(c.replace("|", "\\|") if i not in (3,) else c
                                           for i, c in enumerate(cells)) + " |")
        lines.append("")
    return "\n".join(lines)


__all__ = ["load", "render", "render_markdown", "ParameterError", "SECTIONS"]
