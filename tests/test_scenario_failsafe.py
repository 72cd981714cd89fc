"""The scenario's ``[failsafe]`` table: defaults, given limits, disabled, documented."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from netsusp_core.errors import ScenarioError
from netsusp_core.failsafe import FailSafeLimits
from netsusp_core.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).parent.parent
DATA = Path(__file__).parent / "data" / "scenarios" / "failsafe"


def test_absent_table_gives_the_documented_defaults_enabled() -> None:
    sc = load_scenario(ROOT / "scenarios" / "table2_a.toml")
    assert sc.failsafe == FailSafeLimits(watchdog_periods=3, ramp_periods=5,
                                         recovery_commands=3, sensor_hold_limit=3)


def test_every_limit_given() -> None:
    sc = load_scenario(DATA / "custom.toml")
    assert sc.failsafe == FailSafeLimits(4, 10, 2, 7)


def test_one_limit_given_keeps_the_other_defaults() -> None:
    assert load_scenario(DATA / "partial.toml").failsafe == FailSafeLimits(ramp_periods=1)


@pytest.mark.parametrize("name", ["disabled.toml", "disabled_with_limits.toml"])
def test_disabled_means_none(name: str) -> None:
    assert load_scenario(DATA / name).failsafe is None


def test_enabled_true_is_the_default() -> None:
    sc = scenario_from_dict({"failsafe": {"enabled": True, "sensor_hold_limit": 9}})
    assert sc.failsafe == FailSafeLimits(sensor_hold_limit=9)


def test_a_bad_limit_names_key_value_and_limit() -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict({"failsafe": {"watchdog_periods": 0}})
    assert str(info.value) == ("failsafe.watchdog_periods: must be a whole number of periods "
                               "in [1, 10000000], got 0")


def test_the_docs_state_the_defaults() -> None:
    text = (ROOT / "docs" / "nodes.md").read_text(encoding="utf-8")
    section = text.split("## The `[failsafe]` table", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| `(\w+)` \| (\w+) \|", section, flags=re.MULTILINE))
    default = FailSafeLimits()
    assert rows == {"enabled": "true", **{k: str(getattr(default, k)) for k in (
        "watchdog_periods", "ramp_periods", "recovery_commands", "sensor_hold_limit")}}
