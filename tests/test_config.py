"""sphinx_lab.config: dotted paths, checked overrides, dict round trips of nested configs."""

import json
from dataclasses import dataclass, field
from typing import Optional

import pytest

from sphinx_lab.config import check_path, config_diff, flatten, from_dict, get_field, override, set_field, to_dict
from sphinx_lab.errors import ConfigError, ConfigKeyError
from sphinx_lab.train import PRESETS, OptimConfig, TrainConfig


@dataclass
class Inner:
    k: int = 1
    """a number"""

    def __post_init__(self):
        if self.k < 0:
            raise ConfigError("k must be >= 0")


@dataclass
class Outer:
    name: str = "x"
    """a name"""
    inner: Inner = field(default_factory=Inner)
    """nested"""
    maybe: Optional[Inner] = None
    """optional nested"""


def test_paths_get_set_and_typos():
    o = Outer()
    set_field(o, "inner.k", 5)
    assert get_field(o, "inner.k") == 5 and o.inner.k == 5
    assert check_path(Outer, "maybe.k") == (Inner, "k")
    with pytest.raises(ConfigKeyError, match="Inner has no field 'kk' \\(in 'inner.kk'\\); did you mean 'k'"):
        set_field(o, "inner.kk", 1)
    with pytest.raises(ConfigKeyError, match="not a nested config"):
        check_path(Outer, "name.x")


def test_override_copies_and_revalidates():
    o = Outer()
    o2 = override(o, {"inner.k": 3, "name": "y"})
    assert (o.inner.k, o.name) == (1, "x") and (o2.inner.k, o2.name) == (3, "y")
    with pytest.raises(ConfigError, match="k must be"):
        override(o, {"inner.k": -1})
    lst = [1, 2]
    o3 = override(o, {"name": lst})
    lst.append(3)
    assert o3.name == [1, 2]  # values are copied, so configs never share a list


def test_round_trip_through_json_of_every_preset():
    for name, cfg in PRESETS.items():
        d = json.loads(json.dumps(to_dict(cfg)))
        back = from_dict(TrainConfig, d)
        assert back == cfg, name
        assert isinstance(back.optim, OptimConfig)
    with pytest.raises(ConfigKeyError, match="no field"):
        from_dict(TrainConfig, {"optim": {"lrr": 1.0}})
    assert from_dict(OptimConfig, {"lr": 0.5, "old_field": 1}, strict=False).lr == 0.5


def test_flatten():
    assert flatten({"a": {"b": 1, "c": {"d": 2}}, "e": [1], "f": {}}) == {"a.b": 1, "a.c.d": 2, "e": [1], "f": {}}


def test_config_diff_ignores_a_field_added_since_only_while_it_is_at_its_default():
    """``old`` is a config written before ``optim.min_steps`` and the whole ``optim.sched`` block
    existed. Present at their defaults they are no difference; set, they are; a field that ``old``
    has and ``new`` dropped, and a changed value, always are."""
    defaults = {"lr": 1.0, "optim": {"epochs": 10, "min_steps": None, "sched": {"kind": "cos", "warm": 0}}}
    old = {"lr": 1.0, "optim": {"epochs": 10}}
    assert config_diff(old, defaults, defaults) == []
    new = {"lr": 1.0, "optim": {"epochs": 10, "min_steps": 500, "sched": {"kind": "cos", "warm": 5}}}
    assert config_diff(old, new, defaults) == ["optim.min_steps", "optim.sched.warm"]
    assert config_diff({**old, "gone": 1}, defaults, defaults) == ["gone"]
    assert config_diff({"lr": 2.0, "optim": {"epochs": 10, "min_steps": None}}, defaults, defaults) == ["lr"]
    # old wrote the field at its default and new changed it: a difference, not "added since"
    assert config_diff({"lr": 1.0, "optim": {"epochs": 10, "min_steps": None}}, new, defaults) == [
        "optim.min_steps",
        "optim.sched.warm",
    ]
    # a key the defaults do not know is never taken for an unset new field
    assert config_diff(old, {**old, "extra": None}, defaults) == ["extra"]
