"""Scenario files: the shipped ones load, the broken ones are refused naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

import netsusp_core.canbus  # noqa: F401  (registers the bus of model = "can": can_bus_demo)
from netsusp_core.errors import ScenarioError
from netsusp_core.experiments import load_paper_tables
from netsusp_core.scenario import load_scenario

ROOT = Path(__file__).parent.parent
BROKEN = Path(__file__).parent / "data" / "scenarios" / "broken"

EXPECTED = {
    "unknown_key.toml": "sampel_period_s",
    "delta_out_of_range.toml": "delivery_probability",
    "delay_not_whole.toml": "controller_to_actuator.delay_bound_s",
    "bad_controller.toml": "controller",
    "not_toml.toml": "not valid TOML",
    "ge_missing.toml": "gilbert_elliott",
    "negative_T.toml": "sample_period_s",
    "bad_road_class.toml": "road.class",
    "negative_delay.toml": "sensor_to_controller.delay_bound_s",
    "bad_outage.toml": "outages",
    "realtime_without_actuator_delay.toml": "realtime mode needs at least one sample",
    "plant_not_table.toml": "plant: must be a table",
    "road_not_table.toml": "road: must be a table",
    "not_utf8.toml": "not UTF-8",
    "period_too_long.toml": "sample_period_s: must be in",
    "bad_mass_reading.toml": "plant.mass_reading",
    "run_too_long.toml": "duration_s: 1000000000 s at T = 0.001 s is 1000000000000 ticks \\(limit 10000000;",
    "bad_frame_format.toml": "frame_format: must be one of 'classic', 'fd'",
    "realtime_fraction_out_of_range.toml": "realtime.deadline_miss_fraction: must be in",
    "realtime_unknown_limit.toml": "realtime.max_jitter_ms: unknown key",
    "realtime_lateness_not_positive.toml": "realtime.lateness_p99_ms: must be in \\(0, inf\\)",
    "vehicle_bad_priority.toml": "vehicle.priority: must be one of 'rate-monotonic', "
                                 "'corners first', 'reversed', got 'lowest first'",
    "vehicle_bad_controller.toml": "vehicle.controller: must be one of 'corner', 'central', "
                                   "got 'decentral'",
    "vehicle_random_network.toml": "network.model: must be 'can' with \\[vehicle\\] \\(the four "
                                   "corners share one CAN bus\\), got 'random'",
    "vehicle_with_watchdog.toml": "failsafe.enabled: must be false with \\[vehicle\\]",
    "vehicle_rta.toml": "sensor_to_controller.delay_bound_s: 'rta' is not available with",
}


def _path(name: str) -> Path:
    """In the corpus, or beside it (the files other tests name by that path)."""
    return BROKEN / name if (BROKEN / name).exists() else BROKEN.parent / name


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_broken_scenarios_name_the_key(name: str) -> None:
    with pytest.raises(ScenarioError, match=EXPECTED[name]) as info:
        load_scenario(_path(name))
    assert name in str(info.value) and isinstance(info.value, ValueError)


def test_table_scenarios_match_the_paper() -> None:
    paper = load_paper_tables()
    for tab in paper["tables"]:
        for letter, row in zip("abcdefgh", tab["rows"], strict=True):
            sc = load_scenario(ROOT / "scenarios" / f"table{tab['table']}_{letter}.toml")
            assert sc.road.gd0 == tab["gd0"]
            assert (sc.m_sc, sc.m_ca) == (round(row["m_sc_s"] * 10), round(row["m_ca_s"] * 10))
            assert sc.sensor_to_controller.model.delivery_probability == row["delta_sc"]
            assert sc.controller_to_actuator.model.delivery_probability == row["delta_ca"]
            assert sc.n_ticks == 200


def test_all_shipped_scenarios_load_and_build() -> None:
    files = sorted((ROOT / "scenarios").glob("*.toml"))
    assert len(files) >= 26
    for f in files:
        sc = load_scenario(f)
        spec = sc.loop_spec()
        assert spec.n_ticks == sc.n_ticks


def test_the_full_vehicle_scenario_loads_with_its_table() -> None:
    sc = load_scenario(ROOT / "scenarios" / "full_vehicle.toml")
    assert sc.vehicle is not None and sc.vehicle.priority == "rate-monotonic"
    assert sc.network is not None and sc.network.background_load == 0.5
    assert (sc.m_sc, sc.m_ca, sc.failsafe, sc.actuator) == (1, 1, None, None)
    quarter = load_scenario(ROOT / "scenarios" / "table2_a.toml")
    assert quarter.vehicle is None


def test_shipped_sweep_grids_load() -> None:
    """scenarios/sweeps/ holds grids for netsusp sweep, not scenarios (their own loader)."""
    import argparse

    from netsusp_nodes.commands.sweep import add_sweep_arguments, job_from_args

    parser = argparse.ArgumentParser()
    add_sweep_arguments(parser)
    files = sorted((ROOT / "scenarios" / "sweeps").glob("*.toml"))
    assert len(files) >= 2
    for f in files:
        job = job_from_args(parser.parse_args(["--scenario", str(f)]))
        assert len(job.grid.points()) > 1


def test_missing_file() -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(BROKEN / "does_not_exist.toml")


def test_frame_format_picks_the_dbc_and_limits_default_to_the_documented_values() -> None:
    fd = load_scenario(ROOT / "tests" / "data" / "scenarios_valid" / "fd_faults.toml")
    assert fd.frame_format == "fd" and fd.dbc_path.name == "netsusp_fd.dbc"
    default = load_scenario(ROOT / "scenarios" / "table2_a.toml")  # names no frame format
    assert default.frame_format == "fd" and default.dbc_path.name == "netsusp_fd.dbc"
    classic = load_scenario(ROOT / "tests" / "data" / "scenarios_valid" / "scripted_lockstep.toml")
    assert classic.frame_format == "classic" and classic.dbc_path.name == "netsusp.dbc"
    limits = default.realtime  # docs/nodes.md states these defaults
    assert (limits.deadline_miss_fraction, limits.lateness_p99_ms, limits.relative_deviation) == (
        0.01, None, 0.25)
    assert default.lateness_limit_ms == pytest.approx(50.0)  # T/2 of T = 0.1 s
