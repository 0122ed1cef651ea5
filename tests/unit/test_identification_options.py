"""[identify] is refused where the fit cannot use it, naming the key and what is allowed; the
bundled defaults and the simulator's own settings pass."""

from __future__ import annotations

import tomllib

import pytest

from fdi_service.config import ConfigError, load_config
from fdi_service.identification.identify import IdentifyOptions


@pytest.mark.parametrize(
    ("key", "value", "allowed"),
    [
        ("dt", 0.0, "must be > 0 s"),
        ("dt", float("nan"), "must be > 0 s"),
        ("false_alarms_per_hour", -1.0, "must be > 0"),
        ("block_s", 0.05, "must be >= dt (0.1 s)"),
        ("holdout_fraction", 1.0, "strictly between 0 and 1"),
        ("min_flight_s", -1.0, "must be >= 0 s"),
        ("window", 0, "whole number >= 1"),
        ("min_pair_flights", 0, "whole number >= 1"),
        ("min_state_flights", 0, "whole number >= 1"),
        ("advised_flights", -1, "must be >= 0 (0: never warn)"),
        ("shape_margin", -0.5, "must be >= 0 (0: the fitted shape)"),
    ],
)
def test_a_value_the_fit_cannot_use_is_refused_by_key(key, value, allowed):
    with pytest.raises(ConfigError) as info:
        IdentifyOptions.from_config({key: value})
    assert info.value.key == f"identify.{key}"
    assert allowed in info.value.allowed


def test_the_defaults_and_the_simulators_settings_pass():
    from sim_bridge import IDENTIFY_CONFIG

    assert IdentifyOptions.from_config(load_config(None).get("identify")) == IdentifyOptions()
    sim = tomllib.loads(IDENTIFY_CONFIG.read_text())["identify"]
    assert IdentifyOptions.from_config(sim).min_pair_flights == 1
    assert IdentifyOptions.from_config(sim).min_state_flights == 1
    assert IdentifyOptions.from_config({"advised_flights": 0}).advised_flights == 0
    assert IdentifyOptions.from_config({"shape_margin": 0.0}).shape_margin == 0.0


@pytest.mark.parametrize(
    ("margin", "words"),
    [(0.0, "the fitted one"), (1.0, "the fitted one plus 1 standard error"),
     (1.5, "the fitted one plus 1.5 standard errors")],
)  # fmt: skip
def test_the_fit_report_says_the_shape_margin_it_was_given(margin, words):
    from fdi_service.identification.fit_report import shape_rule

    assert shape_rule(margin) == words
