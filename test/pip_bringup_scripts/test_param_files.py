"""One parameter source: the three ``config/<node>.yaml`` files and the README's parameter tables are generated
from the nodes' specs (``make params``), are up to date, and read back as the specs' defaults, types included."""
from __future__ import annotations

import math

import pytest
import yaml

from pip_bringup_scripts import param_files
from pip_kinematics.runtime.params import ConfigError, ParamSpec, resolve


def test_the_generated_files_are_up_to_date():
    assert param_files.stale() == [], "run `make params` and commit the result"


def test_the_readme_holds_a_table_per_node():
    text = param_files.README.read_text()
    section = text.split(param_files.BEGIN, 1)[1].split(param_files.END, 1)[0]
    for node, _, specs in param_files.node_specs():
        assert f"#### `{node}`" in section
        assert all(f"| `{s.name}` |" in section for s in specs), node


def _same(a, b) -> bool:
    if isinstance(b, (list, tuple)):
        return isinstance(a, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(b, float) and math.isnan(b):
        return isinstance(a, float) and math.isnan(a)
    return a == b and type(a) is type(b)


@pytest.mark.parametrize("node", ["imu_ingest", "kinematics", "physics"])
def test_every_yaml_reads_back_as_the_defaults(node):
    (package, specs), = [(p, s) for n, p, s in param_files.node_specs() if n == node]
    path = param_files.REPO / package / "config" / f"{node}.yaml"
    values = yaml.safe_load(path.read_text())[f"/**/{node}"]["ros__parameters"]
    assert set(values) == {s.name for s in specs}
    for s in specs:
        assert _same(values[s.name], s.default), (s.name, values[s.name], s.default)


def test_a_configuration_error_is_its_own_type():
    """A bad value is a ConfigError naming the rule (the nodes answer it with one line and exit 2); a
    programming error is not one."""
    specs = [ParamSpec("rate", 60.0, "Hz", min=1.0, max=1000.0), ParamSpec("mode", "a", "", choices=("a", "b"))]
    with pytest.raises(ConfigError, match=r"rate=0.5 is outside \[1.0, 1000.0\]"):
        resolve(specs, {"rate": 0.5})
    with pytest.raises(ConfigError, match="mode='c' is not one of"):
        resolve(specs, {"mode": "c"})
    with pytest.raises(ConfigError, match="unknown parameter"):
        resolve(specs, {"nope": 1})
    assert resolve(specs, {"rate": 30.0}) == {"rate": 30.0, "mode": "a"}
    assert not issubclass(TypeError, ConfigError) and issubclass(ConfigError, ValueError)
