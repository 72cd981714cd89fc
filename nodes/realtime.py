"""``--rt``: run a node under SCHED_FIFO, its memory locked, optionally on one CPU.

Three requests to the kernel, each on its own (docs/nodes.md, *Realtime scheduling*):

* ``SCHED_FIFO`` at a priority 1..99 (:func:`os.sched_setscheduler`; needs root,
  CAP_SYS_NICE or an RLIMIT_RTPRIO at least that high);
* ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (no page fault in a tick; needs CAP_IPC_LOCK or
  an RLIMIT_MEMLOCK above the process's size, tens of MiB with numpy);
* the CPU the launcher picked (:func:`os.sched_setaffinity`), when it picked one.

A step the kernel refuses is one log line naming the step and the errno, and the run
goes on under what did work.  :func:`policy` reads back what the process runs under --
from the kernel, not from the request -- for the node's report.  Every thread of the
process gets the policy and the CPU (Linux keeps both per thread; numpy's BLAS pool
starts threads at import).
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import logging
import os
from collections.abc import Sequence
from typing import Any

__all__ = ["DEFAULT_PRIORITY", "priority_arg", "add_rt_arguments", "rt_argv", "spread_cpus",
           "apply", "policy"]

log = logging.getLogger("netsusp.nodes")

#: ``--rt`` without a value: SCHED_FIFO priority 50, the middle of the range (the
#: kernel's threaded interrupt handlers run at 50 too).
DEFAULT_PRIORITY = 50
#: SCHED_FIFO's priorities on Linux (sched(7)).
PRIORITY_RANGE = (1, 99)
#: mlockall(2) flags (<sys/mman.h>).
MCL_CURRENT, MCL_FUTURE = 1, 2
#: How many nodes a run has: one CPU each, or no pinning (see :func:`spread_cpus`).
NODES_PER_RUN = 4

#: What each refusal needs, for its log line.
NEEDS = {"SCHED_FIFO": "root, CAP_SYS_NICE or RLIMIT_RTPRIO (ulimit -r) >= the priority",
         "mlockall": "root, CAP_IPC_LOCK or RLIMIT_MEMLOCK (ulimit -l) above the process size",
         "affinity": "a CPU in the process's allowed set (taskset, the cgroup's cpuset)"}


def priority_arg(text: str) -> int:
    """argparse type of ``--rt``: an integer SCHED_FIFO priority within 1..99."""
    lo, hi = PRIORITY_RANGE
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"{text!r}: SCHED_FIFO priority must be an integer "
                                         f"{lo}..{hi}")
    return value


def cpu_arg(text: str) -> int:
    """argparse type of ``--rt-cpu``: a CPU this process may run on."""
    allowed = sorted(os.sched_getaffinity(0))
    try:
        value = int(text)
    except ValueError:
        value = None
    if value not in allowed:
        raise argparse.ArgumentTypeError(f"{text!r}: not a CPU this process may use "
                                         f"({','.join(map(str, allowed))})")
    return int(text)


def cpus_arg(text: str) -> list[int]:
    """argparse type of the launcher's ``--rt-cpus``: a comma list of allowed CPUs."""
    return [cpu_arg(t) for t in text.split(",")]


def add_rt_arguments(parser: argparse.ArgumentParser, *, launcher: bool) -> None:
    """``--rt [PRIORITY]``; a node's ``--rt-cpu N``, the launcher's ``--rt-cpus LIST``."""
    parser.add_argument("--rt", nargs="?", const=DEFAULT_PRIORITY, type=priority_arg,
                        metavar="PRIORITY", help="realtime scenarios: SCHED_FIFO at PRIORITY "
                        f"(1..99, default {DEFAULT_PRIORITY}), mlockall, and a CPU each node "
                        "where there is one per node; what the kernel refuses is said in one "
                        "line and the run goes on (docs/nodes.md, Realtime scheduling)")
    if launcher:
        parser.add_argument("--rt-cpus", type=cpus_arg, metavar="LIST", help="with --rt: pin "
                            "the nodes round-robin to these CPUs (default: one CPU per node "
                            f"where {NODES_PER_RUN} are allowed, else no pinning)")
    else:
        parser.add_argument("--rt-cpu", type=cpu_arg, metavar="N",
                            help="with --rt: run on CPU N only (the launcher picks it)")


def spread_cpus(names: Sequence[str], cpus: Sequence[int] | None = None) -> dict[str, int]:
    """The CPU of each node: round-robin over ``cpus`` when given, else over the allowed
    CPUs only when there is one per node.

    With fewer CPUs than nodes no node is pinned: the kernel's realtime scheduler already
    puts a woken SCHED_FIFO task on a CPU that runs nothing of its priority, where a pinned
    one would wait for the other node on its CPU (4 nodes on this 2-core machine).
    """
    if cpus is None:
        allowed = sorted(os.sched_getaffinity(0))
        if len(allowed) < len(names):
            return {}
        cpus = allowed
    return {name: cpus[i % len(cpus)] for i, name in enumerate(names)}


def rt_argv(priority: int | None, cpu: int | None = None) -> list[str]:
    """The node options that ask for ``--rt priority`` (and ``--rt-cpu``)."""
    if priority is None:
        return []
    return ["--rt", str(priority), *(["--rt-cpu", str(cpu)] if cpu is not None else [])]


def _tasks() -> list[int]:
    """The process's thread ids (0, the caller, where /proc is missing)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _refused(step: str, what: str, exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
    line = f"--rt: {what} refused ({name}: {exc.strerror}); needs {NEEDS[step]}"
    log.warning("%s; going on without it", line)
    return f"{what}: {name}"


def apply(priority: int, cpu: int | None = None) -> list[str]:
    """Ask for SCHED_FIFO at ``priority``, mlockall and (``cpu``) one CPU; each refusal is
    one warning line.  Returns the refusals (``"SCHED_FIFO 50: EPERM"``...)."""
    refused = []
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            code = ctypes.get_errno()
            raise OSError(code, os.strerror(code))
    except (OSError, AttributeError) as exc:
        if not isinstance(exc, OSError) or exc.errno is None:  # no libc, or no mlockall in it
            exc = OSError(errno.ENOSYS, f"no mlockall here: {exc}")
        refused.append(_refused("mlockall", "mlockall", exc))
    steps: list[tuple[str, str, Any]] = []
    if cpu is not None:
        steps.append(("affinity", f"CPU {cpu}", lambda t: os.sched_setaffinity(t, {cpu})))
    steps.append(("SCHED_FIFO", f"SCHED_FIFO {priority}", lambda t: os.sched_setscheduler(
        t, os.SCHED_FIFO, os.sched_param(priority))))
    for step, what, call in steps:
        try:
            for tid in _tasks():
                try:
                    call(tid)
                except ProcessLookupError:  # a thread that ended since it was listed
                    pass
        except (OSError, AttributeError) as exc:
            if not isinstance(exc, OSError) or exc.errno is None:  # not Linux
                exc = OSError(errno.ENOSYS, f"not supported here: {exc}")
            refused.append(_refused(step, what, exc))
    return refused


def _locked_kib() -> int:
    """VmLck of /proc/self/status [KiB] (0 where it cannot be read)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


POLICIES = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH",
                                        "SCHED_IDLE") if hasattr(os, n)}


def policy(refused: Sequence[str] = ()) -> dict[str, Any]:
    """What this process runs under, read from the kernel: ``policy`` (``SCHED_FIFO``,
    ``SCHED_OTHER``...), ``priority`` (its SCHED_FIFO priority, 0 otherwise), ``nice``,
    ``mlockall`` (memory locked: VmLck > 0), ``locked_kib``, ``cpus`` (allowed CPUs) and
    the ``refused`` requests."""
    kib = _locked_kib()
    return {"policy": POLICIES.get(os.sched_getscheduler(0), str(os.sched_getscheduler(0))),
            "priority": os.sched_getparam(0).sched_priority,
            "nice": os.getpriority(os.PRIO_PROCESS, 0), "mlockall": kib > 0,
            "locked_kib": kib, "cpus": sorted(os.sched_getaffinity(0)), "refused": list(refused)}
