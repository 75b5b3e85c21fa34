"""The parameter files generated from the nodes' specs: ``config/<node>.yaml`` of each node and the README's
parameter reference (between the ``<!-- parameters:begin -->`` / ``<!-- parameters:end -->`` markers).

    python -m pip_bringup_scripts.param_files [--check]     (make params)

Without ``--check`` the files are rewritten; with it, the stale ones are listed and the exit status is 1 (a test
runs the check).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
BEGIN, END = "<!-- parameters:begin -->", "<!-- parameters:end -->"

INTROS = {
    "imu_ingest": "Read-only parameters can only be given at start-up; the others can be changed at run time\n"
                  "(ros2 param set /pip/imu_ingest sync.tolerance 0.006), validated before they apply. Keep\n"
                  "floating-point values written with a decimal point (0.0, not 0): rclpy refuses an integer "
                  "for a double.",
    "kinematics": "All are read-only (given at start-up).",
    "physics": "All are read-only (the model is built once at start). The <group>.<field> parameters are the\n"
               "fields of pip_physics.core.config.PhysicsConfig, validated by the config dataclasses (an invalid\n"
               "value: one error line, exit status 2).",
}


def node_specs() -> list[tuple[str, str, list]]:
    """(node, package, specs) of every node of the graph, in graph order."""
    from pip_kinematics.runtime.graph import GRAPH
    from pip_kinematics.runtime.ingest_stage import PARAMETERS as INGEST
    from pip_kinematics.runtime.kinematics_stage import PARAMETERS as KINEMATICS
    from pip_physics.runtime.physics_stage import all_parameters

    specs = {"imu_ingest": list(INGEST), "kinematics": list(KINEMATICS), "physics": all_parameters()}
    return [(n.name, n.package, specs[n.name]) for n in GRAPH.nodes]


def generated() -> dict[Path, str]:
    """{path: text} of every generated file (the README with its parameter section replaced)."""
    from pip_kinematics.runtime.params import params_table, params_yaml

    out: dict[Path, str] = {}
    sections = []
    for node, package, specs in node_specs():
        out[REPO / package / "config" / f"{node}.yaml"] = params_yaml(node, package, specs, INTROS[node])
        sections.append(f"#### `{node}` ({package}, `config/{node}.yaml`)\n\n{params_table(specs)}\n")
    readme = README.read_text()
    if BEGIN in readme and END in readme:
        head, rest = readme.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        out[README] = head + BEGIN + "\n\n" + "\n".join(sections) + "\n" + END + tail
    return out


def stale() -> list[Path]:
    """The generated files whose content differs from the specs (or that are missing)."""
    return [p for p, text in generated().items() if not p.is_file() or p.read_text() != text]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pip_bringup_scripts.param_files", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="list stale files, exit 1 if any (write nothing)")
    args = ap.parse_args(argv)
    if args.check:
        old = stale()
        for p in old:
            print(f"stale: {p.relative_to(REPO)} (run: make params)")
        return 1 if old else 0
    for p, text in generated().items():
        if not p.is_file() or p.read_text() != text:
            p.write_text(text)
            print(f"wrote {p.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
