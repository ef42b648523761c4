"""The one formatter over pydantic's structured errors (orchestrator.tomlcheck):
every record error names the file, the key, the value and what is allowed."""

from __future__ import annotations

import copy

import pytest

from orchestrator.batch.spec import sweep_from_dict
from orchestrator.studies.experiments import (
    experiment_from_dict,
    experiment_to_dict,
    load_experiment,
)
from vargain.errors import ConfigurationError


def _exp() -> dict:
    return copy.deepcopy(experiment_to_dict(load_experiment("sofpd-vs-pd")))


def _message(data: dict) -> str:
    with pytest.raises(ConfigurationError) as info:
        experiment_from_dict(data, source="exp.toml")
    assert isinstance(info.value, ValueError)
    return str(info.value)


def test_a_misspelt_key_gets_the_allowed_keys_and_the_closest_one() -> None:
    data = _exp()
    data["stop_tme"] = 3.0
    msg = _message(data)
    assert msg.startswith("exp.toml: top level: unknown key(s) 'stop_tme'; allowed: claims, ")
    assert msg.endswith("did you mean 'stop_time'?")


def test_every_field_error_is_one_line_naming_key_and_value() -> None:
    data = _exp()
    data["stop_time"] = "long"
    data["controllers"][0]["parameters"] = {"k_pu": [1]}
    data["plant"]["fmu"] = ""
    lines = _message(data).splitlines()
    assert lines == [
        "exp.toml: stop_time must be a number; got 'long'",
        "exp.toml: plant.fmu must be a non-empty string; got ''",
        "exp.toml: controllers[0].parameters.k_pu must be a number, boolean or string; got [1]",
    ]


def test_a_choice_and_a_bool_say_what_is_allowed() -> None:
    data = _exp()
    data["claims"][0]["quantifier"] = "every"
    data["metrics"]["cartesian"] = 1
    lines = _message(data).splitlines()
    assert "exp.toml: metrics.cartesian must be true or false; got 1" in lines
    assert "exp.toml: claims[0].quantifier must be one of all, any; got 'every'" in lines


def test_missing_keys_of_one_table_are_one_line_with_the_parameter_target() -> None:
    spec = {
        "name": "s",
        "experiment": "sofpd-vs-pd",
        "parameters": [{"target": "plant.payload", "range": {"num": 3}}],
    }
    with pytest.raises(ConfigurationError) as info:
        sweep_from_dict(spec, source="s.toml")
    assert (
        str(info.value)
        == "s.toml: parameters[0] (plant.payload).range: missing keys 'start', 'stop'"
    )


def test_the_internal_source_field_is_not_a_toml_key() -> None:
    data = _exp()
    data["source"] = "elsewhere.toml"
    assert "unknown key(s) 'source'" in _message(data)
