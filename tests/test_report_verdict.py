"""The realtime verdict: the run's timing and deviation against the scenario's limits."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from netsusp_core.scenario import RealtimeLimits, load_scenario
from netsusp_nodes.clocks import TimingSummary
from netsusp_nodes.reports import NodeReport
from netsusp_nodes.run.result import verdict

SCENARIO = load_scenario(Path(__file__).parent.parent / "scenarios" / "realtime_10ms.toml")


def _report(node: str, events: int, misses: int, p99_ms: float) -> NodeReport:
    timing = TimingSummary(events, 0.1, p99_ms, 2 * p99_ms, misses)
    return NodeReport(node=node, ticks=events, rejected={}, e2e={}, timing=timing, bus_errors=0)


def test_kept_time_within_every_default_limit() -> None:
    v = verdict(SCENARIO, _report("plant", 300, 1, 1.2), _report("controller", 300, 2, 4.9), 0.1)
    # 3 of 600 gates late = 0.5 % <= 1 %; p99 4.9 ms <= T/2 = 5 ms; 10 % <= 25 %
    assert v.kept_time and [c.ok for c in v.checks] == [True, True, True]
    assert v.line().startswith("realtime verdict: kept time")


def test_each_limit_fails_on_its_own_and_the_line_names_it() -> None:
    late = verdict(SCENARIO, _report("plant", 300, 4, 1.0), _report("controller", 300, 3, 1.0), 0.0)
    assert not late.kept_time and late.checks[0].value == 7 / 600  # 1.17 % > 1 %
    assert "deadline misses" in late.line() and "lateness" not in late.line()
    slow = verdict(SCENARIO, _report("plant", 300, 0, 5.1), _report("controller", 300, 0, 1.0), 0.0)
    assert [c.ok for c in slow.checks] == [True, False, True] and "5.1 ms > 5 ms" in slow.line()
    off = verdict(SCENARIO, _report("plant", 300, 0, 1.0), _report("controller", 300, 0, 1.0), 0.3)
    assert [c.ok for c in off.checks] == [True, True, False]


def test_the_scenarios_limits_replace_the_defaults() -> None:
    strict = dataclasses.replace(SCENARIO, realtime=RealtimeLimits(0.0, 0.5, 0.01))
    v = verdict(strict, _report("plant", 300, 1, 1.0), _report("controller", 300, 0, 0.2), 0.0)
    assert [c.limit for c in v.checks] == [0.0, 0.5, 0.01]
    assert [c.ok for c in v.checks] == [False, False, True]
