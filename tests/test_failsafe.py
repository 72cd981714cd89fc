"""The fail-safe (netsusp_core.failsafe) against sequences worked out by hand, and the
engine with it: what it does to the applied force, and that it does nothing when no
command is missing."""

from __future__ import annotations

import numpy as np
import pytest

from netsusp_core.channels import ChannelModel, Outage
from netsusp_core.errors import ParameterError
from netsusp_core.failsafe import ActuatorMode, ActuatorWatchdog, FailSafeLimits, SensorHoldLimit
from netsusp_core.scenario import load_scenario
from netsusp_core.simulator import LoopSpec, simulate

T, F = True, False
N, FS, REC = ActuatorMode.NORMAL, ActuatorMode.FAIL_SAFE, ActuatorMode.RECOVERING

# N_w = 3, N_r = 4, K = 2, m_ca = 0.  Worked by hand from the state machine in the
# module docstring: the third miss in a row enters FAIL_SAFE and the gain falls a
# quarter a period; the second fresh command in a row starts RECOVERING.
FRESH = [T, T, F, F, F, F, F, F, F, T, T, T, T, T, T, F, F, F, T]
GAIN = [1, 1, 1, 1, .75, .5, .25, 0, 0, 0, .25, .5, .75, 1, 1, 1, 1, .75, .5]
MODE = [N, N, N, N, FS, FS, FS, FS, FS, FS, REC, REC, REC, N, N, N, N, FS, FS]


def _run(fresh: list[bool], limits: FailSafeLimits, m_ca: int = 0) -> tuple[list, list]:
    dog = ActuatorWatchdog(limits, m_ca, 1)
    gains, modes = [], []
    for k, f in enumerate(fresh):
        gains.append(float(dog.step(k, np.array([f]))[0]))
        modes.append(ActuatorMode(int(dog.mode[0])))
    return gains, modes


def test_watchdog_follows_the_hand_worked_sequence() -> None:
    gains, modes = _run(FRESH, FailSafeLimits(3, 4, 2))
    assert gains == GAIN
    assert modes == MODE


def test_a_relapse_while_recovering_ramps_down_from_where_it_was() -> None:
    # N_w = 1: fail-safe at k=0; K = 2: recovering at k=2; lost again at k=3
    gains, modes = _run([F, T, T, F, F], FailSafeLimits(1, 4, 2))
    assert gains == [.75, .5, .75, .5, .25]
    assert modes == [FS, FS, REC, FS, FS]


def test_ticks_before_the_first_command_can_arrive_are_not_watched() -> None:
    gains, modes = _run([F] * 5 + [T], FailSafeLimits(3, 2, 1), m_ca=5)
    assert gains == [1.0] * 6 and set(modes) == {N}


def test_watchdog_runs_loops_independently() -> None:
    rng = np.random.default_rng(3)
    fresh = rng.random((40, 6)) < 0.5
    limits = FailSafeLimits(2, 3, 2)
    batch = ActuatorWatchdog(limits, 1, 6)
    together = np.array([batch.step(k, fresh[k]) for k in range(40)])
    for s in range(6):
        alone, _ = _run(list(fresh[:, s]), limits, m_ca=1)
        assert together[:, s].tolist() == alone


def test_controller_stops_commanding_after_its_hold_limit_and_resumes() -> None:
    hold = SensorHoldLimit(FailSafeLimits(sensor_hold_limit=2), 1, 1)
    valid = [bool(hold.step(k, np.array([f]))[0]) for k, f in enumerate([F, T, F, F, F, F, T])]
    assert valid == [T, T, T, T, F, F, T]  # k=0 is before m_sc; holds 1, 2, 3, 4, then 0


@pytest.mark.parametrize("key", ["watchdog_periods", "ramp_periods", "recovery_commands",
                                 "sensor_hold_limit"])
@pytest.mark.parametrize("value", [0, -1, 1.5, True])
def test_limits_refuse_what_is_not_a_count_of_periods(key: str, value: object) -> None:
    with pytest.raises(ParameterError, match=key):
        FailSafeLimits(**{key: value})  # type: ignore[arg-type]


def _spec(failsafe: FailSafeLimits | None, outage: tuple[float, float] | None = None,
          ) -> tuple[LoopSpec, object]:
    sc = load_scenario("scenarios/table2_a.toml")
    system = sc.system()
    ca = sc.controller_to_actuator.model
    perfect = ChannelModel(delay_bound_samples=ca.delay_bound_samples)
    if outage is not None:
        perfect = ChannelModel(delay_bound_samples=ca.delay_bound_samples,
                               outages=(Outage(*outage),))
    sc_perfect = ChannelModel(delay_bound_samples=sc.sensor_to_controller.model.delay_bound_samples)
    spec = LoopSpec(system, sc_perfect, perfect, sc.n_ticks, failsafe)
    return spec, sc.design(system).law


def test_without_a_missing_command_the_fail_safe_changes_nothing() -> None:
    spec, law = _spec(FailSafeLimits())
    plain, _ = _spec(None)
    a, b = simulate(spec, law, [1, 2]), simulate(plain, law, [1, 2])
    assert np.array_equal(a.u_applied, b.u_applied) and np.array_equal(a.y, b.y)
    assert (a.actuator_mode == ActuatorMode.NORMAL).all() and a.command_valid.all()


def test_an_outage_ramps_the_force_to_zero_and_back() -> None:
    limits = FailSafeLimits(watchdog_periods=3, ramp_periods=5, recovery_commands=3)
    spec, law = _spec(limits, outage=(5.0, 8.0))  # commands sent in [5 s, 8 s) are lost
    res = simulate(spec, law, [4])
    hold, _ = _spec(None, outage=(5.0, 8.0))
    paper = simulate(hold, law, [4])
    T_s, m = spec.system.plant.T, spec.system.m_ca
    first_lost = round(5.0 / T_s) + m  # the release tick of the first lost command
    mode = res.actuator_mode[0]
    enter = first_lost + 2  # the third period in a row without one
    assert mode[enter - 1] == ActuatorMode.NORMAL and mode[enter] == ActuatorMode.FAIL_SAFE
    u, u_hold = res.u_applied[0], paper.u_applied[0]
    # the paper holds the last command; the watchdog scales it by 4/5, 3/5, ... then 0 N
    held = u_hold[enter]
    assert u_hold[enter:enter + 5] == pytest.approx([held] * 5)
    assert u[enter:enter + 5] == pytest.approx(held * np.array([.8, .6, .4, .2, 0.0]))
    last_lost = round(8.0 / T_s) - 1 + m
    assert (u[enter + 4:last_lost + 1] == 0.0).all()  # passive to the end of the outage
    back = last_lost + 3  # three fresh commands in a row: RECOVERING
    assert mode[back] == ActuatorMode.RECOVERING and mode[back + 5] == ActuatorMode.NORMAL
