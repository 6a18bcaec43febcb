"""RuleParams validate on construction and name the offending parameter."""

import math

import msgspec
import pytest

from shiner_uav.config import ConfigError, decode
from shiner_uav.core.params import RuleParams

GOOD = dict(c1=0.1, c2_m=0.1, radius_m=0.2, weight=20.0, spacing_m=0.08)


@pytest.mark.parametrize("name, value", [("radius_m", -0.2), ("c1", 0.0), ("weight", -1.0), ("spacing_m", math.nan), ("c2_m", math.inf), ("sigma_const_m", -1.0)])
def test_bad_value_names_the_parameter(name, value):
    with pytest.raises(ValueError, match=name):
        RuleParams(**{**GOOD, name: value})


def test_unknown_key_in_config_is_named():
    with pytest.raises(ConfigError, match="radius"):
        decode({**GOOD, "radius": 0.2}, RuleParams, "[rule]")


def test_nan_from_toml_is_named_with_its_path():
    with pytest.raises(ConfigError, match="weight"):
        decode({**GOOD, "weight": math.nan}, RuleParams, "[rule]")


def test_params_are_frozen():
    p = RuleParams(**GOOD)
    with pytest.raises(AttributeError):
        p.c1 = 1.0  # type: ignore[misc]


def test_factor_switches():
    p = RuleParams(**GOOD)
    assert p.with_factors("env").effective_weight == 0.0
    assert p.with_factors("social").environment is False
    assert p.with_factors("both") == p
    with pytest.raises(ValueError, match="factors"):
        p.with_factors("neither")
    assert isinstance(msgspec.to_builtins(p), dict)
