"""``--rt``: SCHED_FIFO, mlockall and a CPU per node, one line per refusal, and the policy
each node ran under in its report, read back from the kernel (nodes/realtime.py).

The refusals are forced two ways: the kernel calls patched to fail (in this process), and
a real run on the udp tier with CAP_SYS_NICE and CAP_IPC_LOCK dropped from the launcher's
capability bounding set, so that the nodes' kernel itself refuses (RLIMIT_RTPRIO 0,
RLIMIT_MEMLOCK far below a node's size).  No timing figure is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from netsusp_nodes import realtime
from netsusp_nodes.cli import node_main
from netsusp_nodes.plant import PlantNode
from netsusp_nodes.run import launch
from netsusp_nodes.run.supervise import NODES

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "tests" / "data" / "scenarios_valid" / "realtime_rt.toml"
LOCKSTEP = ROOT / "tests" / "data" / "scenarios_valid" / "virtual_faults.toml"


@pytest.mark.parametrize(("value", "shown"), [("0", "'0'"), ("100", "'100'"), ("-5", "'-5'"),
                                              ("fifty", "'fifty'"), ("2.5", "'2.5'")])
def test_a_bad_priority_is_one_line_naming_the_value_and_the_range(
        capsys: pytest.CaptureFixture[str], value: str, shown: str) -> None:
    for call in (lambda: node_main(PlantNode, "plant", ["--scenario", str(SCENARIO),
                                                        f"--rt={value}"]),
                 lambda: launch.main(["--scenario", str(SCENARIO), f"--rt={value}"])):
        with pytest.raises(SystemExit) as exit_:
            call()
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and shown in err and "1..99" in err and "--rt" in err


def test_priority_bounds_and_default() -> None:
    assert realtime.priority_arg("1") == 1 and realtime.priority_arg("99") == 99
    args = launch.build_parser().parse_args(["--scenario", "x", "--rt"])
    assert args.rt == realtime.DEFAULT_PRIORITY == 50 and args.rt_cpus is None
    assert launch.build_parser().parse_args(["--scenario", "x"]).rt is None


def test_a_cpu_the_process_may_not_use_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    bad = str(max(os.sched_getaffinity(0)) + 1)
    with pytest.raises(SystemExit):
        launch.main(["--scenario", str(SCENARIO), "--rt", "--rt-cpus", f"0,{bad}"])
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"'{bad}'" in err and "--rt-cpus" in err


def test_the_launcher_spreads_nodes_over_cpus_round_robin_or_not_at_all() -> None:
    assert realtime.spread_cpus(NODES, [2, 3]) == {"sensor": 2, "controller": 3,
                                                   "injector": 2, "plant": 3}
    allowed = sorted(os.sched_getaffinity(0))
    expected = {} if len(allowed) < len(NODES) else {n: allowed[i % len(allowed)]
                                                      for i, n in enumerate(NODES)}
    assert realtime.spread_cpus(NODES) == expected
    assert realtime.rt_argv(None, 1) == [] and realtime.rt_argv(7) == ["--rt", "7"]
    assert realtime.rt_argv(7, 1) == ["--rt", "7", "--rt-cpu", "1"]


class _Libc:
    """A libc whose mlockall fails with errno ``code``."""

    def __init__(self, code: int) -> None:
        self.code = code

    def mlockall(self, flags: int) -> int:
        assert flags == realtime.MCL_CURRENT | realtime.MCL_FUTURE
        ctypes.set_errno(self.code)
        return -1


def _refuse(monkeypatch: pytest.MonkeyPatch, code: int) -> list[str]:
    calls: list[str] = []

    def denied(name: str) -> Any:
        def call(*args: object) -> None:
            calls.append(name)
            raise PermissionError(code, os.strerror(code))
        return call

    monkeypatch.setattr(ctypes, "CDLL", lambda *a, **k: _Libc(code))
    monkeypatch.setattr(os, "sched_setscheduler", denied("sched_setscheduler"))
    monkeypatch.setattr(os, "sched_setaffinity", denied("sched_setaffinity"))
    return calls


@pytest.mark.parametrize("code", [errno.EPERM, errno.ENOMEM])
def test_each_refused_step_is_one_line_and_nothing_raises(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, code: int) -> None:
    before = realtime.policy()
    calls = _refuse(monkeypatch, code)
    with caplog.at_level(logging.INFO, logger="netsusp.nodes"):
        refused = realtime.apply(42, cpu=0)
    name = errno.errorcode[code]
    assert refused == [f"mlockall: {name}", f"CPU 0: {name}", f"SCHED_FIFO 42: {name}"]
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3 and all(r.levelno == logging.WARNING for r in caplog.records)
    for line, what in zip(lines, ("mlockall", "CPU 0", "SCHED_FIFO 42"), strict=True):
        assert line.startswith(f"--rt: {what} refused ({name}") and "going on" in line
        assert "\n" not in line
    assert calls == ["sched_setaffinity", "sched_setscheduler"]  # stopped at the first thread
    after = realtime.policy(refused)  # read from the kernel: nothing changed
    assert after == before | {"refused": refused}
    assert set(after) == {"policy", "priority", "nice", "mlockall", "locked_kib", "cpus",
                          "refused"}


def test_without_libc_mlockall_is_one_line_too(monkeypatch: pytest.MonkeyPatch,
                                                caplog: pytest.LogCaptureFixture) -> None:
    def no_libc(*args: object, **kwargs: object) -> object:
        raise OSError("no libc")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: None)
    with caplog.at_level(logging.WARNING, logger="netsusp.nodes"):
        assert realtime.apply(10) == ["mlockall: ENOSYS"]
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith("--rt: mlockall refused (ENOSYS")


def test_the_policy_is_read_from_the_kernel() -> None:
    got = realtime.policy()
    assert got["policy"] == {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO"}.get(
        os.sched_getscheduler(0), got["policy"])
    assert got["cpus"] == sorted(os.sched_getaffinity(0))
    assert got["nice"] == os.getpriority(os.PRIO_PROCESS, 0)
    vmlck = [int(ln.split()[1]) for ln in Path("/proc/self/status").read_text().splitlines()
             if ln.startswith("VmLck:")]
    assert got["locked_kib"] == vmlck[0] and got["mlockall"] is (vmlck[0] > 0)


def _fifo_allowed() -> str | None:
    """Why SCHED_FIFO cannot be tried here (None: it can), checked in a child process."""
    probe = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, "
                            "os.SCHED_FIFO, os.sched_param(1))"], capture_output=True, text=True)
    return None if probe.returncode == 0 else "SCHED_FIFO refused here: " + (
        probe.stderr.strip().splitlines() or ["?"])[-1]


def _run(tmp_path: Path, run_id: str, *extra: str, prefix: tuple[str, ...] = ()) -> tuple[
        subprocess.CompletedProcess[str], Path]:
    p = subprocess.run([*prefix, sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario",
                        str(SCENARIO), "--transport", "udp", "--insecure", "--results",
                        str(tmp_path), "--run-id", run_id, *extra],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    return p, tmp_path / run_id


def _reports(run: Path) -> dict[str, dict[str, Any]]:
    metrics = json.loads((run / "metrics.json").read_text())
    own = {n: json.loads((run / f"{n}.json").read_text())["scheduling"] for n in NODES}
    assert {n: metrics["controller_node" if n == "controller" else n]["scheduling"]
            for n in NODES} == own  # metrics.json carries each node's as it wrote it
    assert 'id="scheduling"' in (run / "report.html").read_text()
    return own


def test_a_udp_realtime_run_with_rt_runs_every_node_at_sched_fifo(tmp_path: Path) -> None:
    if (why := _fifo_allowed()) is not None:
        pytest.skip(why)
    cpus = sorted(os.sched_getaffinity(0))
    p, run = _run(tmp_path, "rt", "--rt", "30", "--rt-cpus", ",".join(map(str, cpus)))
    assert p.returncode == 0, p.stderr + p.stdout[-2000:]
    for i, (name, got) in enumerate(_reports(run).items()):
        assert got["policy"] == "SCHED_FIFO" and got["priority"] == 30, (name, got)
        assert got["mlockall"] is True and got["locked_kib"] > 0 and got["refused"] == []
        assert got["cpus"] == [cpus[i % len(cpus)]]  # pinned round-robin in NODES order
    assert "scheduling: plant SCHED_FIFO 30 mlockall" in p.stdout


def test_where_the_kernel_refuses_one_line_each_and_the_run_goes_on(tmp_path: Path) -> None:
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root (the udp tier's namespace) and setpriv to drop capabilities")
    drop = ("setpriv", "--bounding-set=-sys_nice,-ipc_lock", "--inh-caps=-sys_nice,-ipc_lock")
    p, run = _run(tmp_path, "refused", "--rt", prefix=drop)
    assert p.returncode == 0, p.stderr + p.stdout[-2000:]
    for name, got in _reports(run).items():
        assert got["policy"] == "SCHED_OTHER" and got["mlockall"] is False, (name, got)
        assert got["refused"] == ["mlockall: ENOMEM", "SCHED_FIFO 50: EPERM"]
        log = (run / f"{name}.log").read_text().splitlines()
        assert len([ln for ln in log if "WARNING --rt:" in ln]) == 2
        assert any("SCHED_FIFO 50 refused (EPERM" in ln for ln in log)


def test_rt_reaches_every_node_and_the_inner_launcher_but_not_a_lockstep_run(tmp_path: Path) -> None:
    args = launch.build_parser().parse_args(["--scenario", str(LOCKSTEP), "--insecure", "--rt"])
    args.rt = None  # as run() leaves it for a lockstep scenario
    commands = launch._node_commands(args, [{"interface": "udp_multicast", "channel": "x"}],
                                     LOCKSTEP, tmp_path)
    assert not any("--rt" in c for cmd in commands.values() for c in cmd)
    args = launch.build_parser().parse_args(["--scenario", str(SCENARIO), "--insecure", "--rt",
                                             "--rt-cpus", "0"])
    commands = launch._node_commands(args, [{"interface": "udp_multicast", "channel": "x"}],
                                     SCENARIO, tmp_path)
    assert all(cmd[-4:] == ["--rt", "50", "--rt-cpu", "0"] for cmd in commands.values())
    inner = launch._inner_argv(args, launch.Tier.UDP, tmp_path / "r")
    assert inner[inner.index("--rt"):inner.index("--rt") + 4] == ["--rt", "50", "--rt-cpus", "0"]


def test_a_node_given_rt_with_a_lockstep_scenario_says_so_once_and_applies_nothing(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    from netsusp_core.scenario import load_scenario
    from netsusp_nodes import cli

    def never(*args: object) -> list[str]:
        raise AssertionError("applied")

    monkeypatch.setattr(realtime, "apply", never)
    args = argparse.Namespace(rt=50, rt_cpu=None)
    with caplog.at_level(logging.INFO, logger="netsusp.nodes"):
        assert cli._rt(args, load_scenario(LOCKSTEP, design=False)) == []
    (line,) = [r.getMessage() for r in caplog.records]
    assert "lockstep: no effect" in line
