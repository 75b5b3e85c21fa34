"""``pip_suite``: the PIP nodes in ONE process and ONE executor (README, "One process (lowest latency)").

Usage::

    pip_suite [--nodes imu_ingest,kinematics,physics]
              [--ros-args [--params-file FILE ...] [-p [NODE:]NAME:=VALUE ...] [-r FROM:=TO ...] [--log-level L]]

The nodes are the separate executables' own ``Node`` classes (:data:`NODE_CLASSES`), built in graph order
(:data:`pip_kinematics.runtime.graph.GRAPH`) and spun by :func:`pip_kinematics.ros.node_common.spin_nodes` (one
executor: :data:`EXECUTOR`, rclpy's EventsExecutor, unless ``PIP_EXECUTOR=single``; SIGINT and SIGTERM stop it
cleanly, exit 0, each node printing its final counts).
Every topic, service, parameter, ``<node>/ready`` and ``/diagnostics`` status is the one the node has as its
own process; between the nodes the messages still go through the ROS topics (so any other subscriber sees them).

Arguments: ``--nodes`` runs a subset (any of the graph's nodes, built in graph order). The ROS arguments
are global (every node gets them: ``--params-file`` files, whose ``/**/<node>:`` sections (the shipped
``config/<node>.yaml``) reach only that node, ``-r``, ``--log-level``), except the NODE-TARGETED parameter rules
``-p <node>:<name>:=<value>``: :func:`split_ros_args` gives each to its node as a node-local argument (rclpy's
``Node(cli_args=...)``), which takes precedence over the global ones. rcl itself would match ``<node>`` against the
root namespace only (``/imu_ingest``, not ``/pip/imu_ingest``: checked with Jazzy's rclpy 7.1), so without this the
rule would reach no node. A plain ``-p <name>:=<value>`` reaches every node that declares ``<name>``. A bare
``-r __node:=...`` would give all nodes one name and is refused (exit 2); ``-r <node>:__node:=<new>`` renames one.

Exit status: 0 on SIGINT / SIGTERM, 2 for bad arguments or an invalid parameter (one line), as the single nodes.

It lives in ``pip_bringup_scripts``, the package that depends on both node packages (``package.xml``) and starts
the graph (``pip-pipeline``, the launch file); the node packages stay as they are.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import textwrap
from typing import Callable, Sequence

from pip_kinematics.runtime.graph import GRAPH

from .processes import exits_130_on_sigint

PROG = "pip_suite"

#: Graph node name -> (module, class): the node classes the separate executables run.
NODE_CLASSES = {
    "imu_ingest": ("pip_kinematics.ros.imu_ingest_node", "ImuIngestNode"),
    "kinematics": ("pip_kinematics.ros.kinematics_node", "KinematicsNode"),
    "physics": ("pip_physics.ros.physics_node", "PhysicsNode"),
}

#: The executor of pip_suite where ``PIP_EXECUTOR`` is unset: rclpy's EventsExecutor (C++). Measured on the
#: 2-core EPYC host of the README table, a hand-over between two nodes in one process (publish -> the next node's
#: callback) took 0.04 ms median with it and 0.77 ms (p99 5 ms) with the SingleThreadedExecutor, which rebuilds
#: its wait set of every entity of the three nodes per wake-up: with it one process gained nothing over three.
EXECUTOR = "events"

PARAM_FLAGS = ("-p", "--param")
REMAP_FLAGS = ("-r", "--remap")


class SuiteArgumentError(ValueError):
    """A command line pip_suite refuses (exit 2, one line)."""


def split_ros_args(ros_args: Sequence[str], nodes: Sequence[str]) -> tuple[list[str], dict[str, list[str]]]:
    """(global ROS arguments, {node: its node-local ROS arguments}) of the arguments after ``--ros-args``.

    Every ``-p <node>:<name>:=<value>`` for a node of ``nodes`` becomes that node's ``-p <name>:=<value>``; one for
    another graph node is dropped (that node does not run here); one for a node outside the graph is an error, as
    is a bare ``__node`` remap (see the module docstring). Everything else stays global, in order."""
    global_args: list[str] = []
    local: dict[str, list[str]] = {n: [] for n in nodes}
    tokens = list(ros_args)
    i = 0
    while i < len(tokens):
        flag = tokens[i]
        value = tokens[i + 1] if i + 1 < len(tokens) else None
        if flag in PARAM_FLAGS and value is not None:
            name, sep, rest = value.partition(":")
            if sep and not rest.startswith("="):       # NODE:NAME:=VALUE (NAME:=VALUE has ':=' right after NAME)
                if name in local:
                    local[name] += ["-p", rest]
                elif name not in GRAPH.names:
                    raise SuiteArgumentError(f"{flag} {value}: no node {name!r} (nodes: {', '.join(GRAPH.names)})")
                i += 2
                continue
        if flag in REMAP_FLAGS and value is not None and value.split(":=")[0] in ("__node", "__name"):
            raise SuiteArgumentError(f"{flag} {value} would give every node one name: rename one node with "
                                     f"{flag} <node>:__node:=<new>")
        global_args.append(flag)
        i += 1
    return global_args, local


def suite_ros_args(node_args: dict[str, Sequence[str]]) -> list[str]:
    """One ``pip_suite`` ROS argument list for the per-node ROS arguments a three-process run gives (``pip-pipeline``
    :func:`~pip_bringup_scripts.pipeline.node_arguments`): each ``--params-file`` once, each node's ``-p NAME:=VALUE``
    as ``-p NODE:NAME:=VALUE``. Other per-node arguments would reach every node: a ValueError."""
    out: list[str] = []
    files: list[str] = []
    for node, args in node_args.items():
        args = list(args)
        for flag, value in zip(args[::2], args[1::2]):
            if flag == "--params-file":
                if value not in files:
                    files.append(value)
            elif flag in PARAM_FLAGS:
                out += ["-p", f"{node}:{value}"]
            else:
                raise ValueError(f"{node}: cannot target {flag} {value} at one node of pip_suite")
        if len(args) % 2:
            raise ValueError(f"{node}: odd argument list {args}")
    return [a for f in files for a in ("--params-file", f)] + out


def parser() -> argparse.ArgumentParser:
    nodes = "\n".join(f"  {n.name:<11} ({n.package}) takes {', '.join(t.name for t in n.subscribes[:1])}"
                      f"{' ...' if len(n.subscribes) > 1 else ''}; publishes {', '.join(t.name for t in n.publishes)}"
                      for n in GRAPH.nodes)
    epilog = textwrap.dedent(f"""\
        nodes (graph order; each one's parameters: `<node> --help` or share/<package>/config/<node>.yaml):
        {{nodes}}

        ROS arguments (after --ros-args; standard rcl syntax, global unless node-targeted):
          --params-file FILE          YAML parameters; /**/<node>: sections reach that node only
          -p NODE:NAME:=VALUE         set one parameter of one node (e.g. -p physics:humanoid.mass_kg:=80.0)
          -p NAME:=VALUE              set NAME on every node that declares it
          -r __ns:=/NS                namespace of every node (default /{GRAPH.namespace})
          -r NODE:FROM:=TO            remap a topic of one node (rcl's node-prefixed remap)
          --log-level LEVEL           debug, info, warn, error, fatal

        environment: PIP_EXECUTOR=events (default here: rclpy's EventsExecutor) | single: the executor all
        nodes share.
        SIGINT / SIGTERM: clean shutdown, exit 0.""").replace("{nodes}", nodes)
    ap = argparse.ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter, epilog=epilog,
        usage=f"{PROG} [-h] [--nodes NODE,...] [--ros-args [-p [NODE:]NAME:=VALUE ...] [--params-file FILE] ...]",
        description="The PIP nodes (imu_ingest, kinematics, physics) in one process and one executor: the same "
                    "topics, parameters and services as the separate executables, the lowest latency.")
    ap.add_argument("--nodes", default=",".join(GRAPH.names),
                    help=f"comma-separated nodes to run (default {','.join(GRAPH.names)})")
    return ap


def parse_command_line(argv: Sequence[str]) -> tuple[list[str], list[str], dict[str, list[str]]]:
    """(nodes, global rcl arguments with the program first, {node: node-local arguments}) of a command line
    (program first). SystemExit(0) for ``--help``, SystemExit(2) for a bad argument (one line)."""
    argv = list(argv)
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    ap = parser()
    own, unknown = ap.parse_known_args(argv[1:cut])
    if unknown:
        ap.error(f"unrecognized arguments: {' '.join(unknown)} (ROS arguments go after --ros-args)")
    wanted = [n.strip() for n in own.nodes.split(",") if n.strip()]
    bad = [n for n in wanted if n not in GRAPH.names]
    if bad or not wanted:
        ap.error(f"--nodes: unknown node(s) {', '.join(bad) or '(none given)'}; nodes: {', '.join(GRAPH.names)}")
    nodes = [n for n in GRAPH.names if n in wanted]
    try:
        global_args, local = split_ros_args(argv[cut + 1:], nodes)
    except SuiteArgumentError as exc:
        ap.error(str(exc))
    rcl_args = [argv[0], *(["--ros-args", *global_args] if cut < len(argv) else [])]
    return nodes, rcl_args, local


def node_factory(name: str, local_args: Sequence[str]) -> Callable[[], object]:
    """A callable building node ``name`` (:data:`NODE_CLASSES`) with its node-local ROS arguments; it imports the
    node's module when called (inside :func:`spin_nodes`, whose handler turns a Ctrl-C there into a clean exit)."""
    def build():
        module, cls = NODE_CLASSES[name]
        node_class = getattr(importlib.import_module(module), cls)
        return node_class(cli_args=["--ros-args", *local_args]) if local_args else node_class()
    return build


@exits_130_on_sigint(PROG)
def main(args: list[str] | None = None) -> int:
    """``pip_suite [--help] [--nodes ...] [--ros-args ...]``; ``args``: the command line, program first."""
    argv = sys.argv if args is None else args
    try:
        nodes, rcl_args, local = parse_command_line(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    from pip_kinematics.ros.node_common import spin_nodes   # rclpy: after --help

    return spin_nodes([node_factory(n, local[n]) for n in nodes], rcl_args, hosted=nodes, executor=EXECUTOR)


if __name__ == "__main__":
    raise SystemExit(main())
