"""Node parameters without ROS: one :class:`ParamSpec` per parameter (name, default, description, limits) is
the single source of the nodes' declarations (``pip_kinematics.ros.node_common.declare_parameters``), their
``--help``, the ``config/*.yaml`` files (:func:`params_yaml`) and the README's parameter tables
(:func:`params_table`); ``make params`` (:mod:`pip_bringup_scripts.param_files`) regenerates the files and a
test holds them equal.

A value that breaks a rule is a :class:`ConfigError` (a user's mistake: one line, exit status 2); any other
exception while building a node is a programming error and is reported as one.
"""
from __future__ import annotations

import textwrap
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable


class ConfigError(ValueError):
    """A configuration the user gave (parameters, weights or calibration files) that cannot be used."""


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: name, default, description and constraints.

    ``min``/``max`` (with optional ``step``) become the ROS descriptor's integer or floating-point range (rclpy
    then rejects out-of-range values itself); ``choices`` and ``check`` are enforced by :meth:`validate`.
    ``read_only`` parameters can only be given at start-up (``--ros-args -p name:=value`` or a YAML file).
    """

    name: str
    default: Any
    description: str
    min: float | int | None = None
    max: float | int | None = None
    step: float | int = 0
    read_only: bool = False
    choices: tuple = ()
    check: Callable[[Any], str | None] | None = field(default=None, compare=False)
    """Returns an error text for an invalid value, None when valid."""

    def validate(self, value: Any) -> str | None:
        """Error text for ``value``, None when it is valid (range, choices and ``check``)."""
        if self.min is not None or self.max is not None:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                if (self.min is not None and value < self.min) or (self.max is not None and value > self.max):
                    return f"{self.name}={value!r} is outside [{self.min}, {self.max}]"
        if self.choices and value not in self.choices:
            return f"{self.name}={value!r} is not one of {list(self.choices)}"
        if self.check is not None:
            return self.check(value)
        return None


def defaults(specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """{name: default} of ``specs``."""
    return {s.name: s.default for s in specs}


def resolve(specs: Iterable[ParamSpec], overrides: dict[str, Any] | None = None,
            cross_check: Callable[[dict[str, Any]], str | None] | None = None) -> dict[str, Any]:
    """The defaults with ``overrides`` applied, validated as the node validates its start-up values; raises
    :class:`ConfigError` (every broken rule in one line) or for a name that is no parameter."""
    specs = list(specs)
    values = defaults(specs)
    unknown = sorted(set(overrides or {}) - set(values))
    if unknown:
        raise ConfigError(f"unknown parameter(s): {', '.join(unknown)}")
    values.update(overrides or {})
    errors = [e for s in specs if (e := s.validate(values[s.name]))]
    if not errors and cross_check is not None and (e := cross_check(dict(values))):
        errors.append(e)
    if errors:
        raise ConfigError("; ".join(errors))
    return values


def yaml_value(v: Any) -> str:
    """A default as YAML 1.1 text that rclpy reads back with the same type."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v if v else '""'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(yaml_value(x) for x in v) + "]"
    if isinstance(v, float):
        if v != v:
            return ".nan"
        text = repr(v)
        mant, _, exp = text.partition("e")
        return f"{mant}.0e{exp}" if exp and "." not in mant else text   # YAML 1.1 needs the dot
    return str(v)


def _limits(s: ParamSpec) -> str:
    extra = []
    if s.min is not None or s.max is not None:
        extra.append(f"{s.min:g}..{s.max:g}")
    if s.choices:
        extra.append("one of " + ", ".join('""' if c == "" else str(c) for c in s.choices))
    if s.read_only:
        extra.append("read-only")
    return "; ".join(extra)


def params_yaml(node: str, package: str, specs: Iterable[ParamSpec], intro: str = "") -> str:
    """The text of ``<package>/config/<node>.yaml``: every parameter with its description, limits and default,
    grouped by the prefix before the first dot."""
    lines = [f"# Parameters of the {node} node ({package}). Values shown are the defaults. Use:",
             f"#   ros2 run {package} {node} --ros-args --params-file this.yaml   (or -p name:=value)"]
    lines += [f"# {line}" if line else "#" for line in intro.splitlines()]
    lines += ["# Generated from the parameter specs by `make params`; do not edit by hand.",
              f"/**/{node}:", "  ros__parameters:"]
    group = None
    for s in specs:
        g = s.name.split(".")[0] if "." in s.name else "node"
        if g != group:
            lines.append(f"    # --- {g}")
            group = g
        limits = _limits(s)
        text = s.description + (f" ({limits})" if limits else "")
        lines += textwrap.wrap(text, 116, initial_indent="    # ", subsequent_indent="    # ")
        lines.append(f"    {s.name}: {yaml_value(s.default)}")
    return "\n".join(lines) + "\n"


def params_table(specs: Iterable[ParamSpec]) -> str:
    """A Markdown table of ``specs``: name, default, limits, description."""
    rows = ["| parameter | default | limits | description |", "|---|---|---|---|"]
    for s in specs:
        desc = s.description.replace("|", "\\|")
        rows.append(f"| `{s.name}` | `{yaml_value(s.default)}` | {_limits(s)} | {desc} |")
    return "\n".join(rows)
