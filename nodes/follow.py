"""A growing candump -L log (``results/<run>/bus.log``) read as a receive-only python-can bus.

The telemetry node follows the run's bus.log on the host whatever the transport tier (the
nodes may be in a VM or a private network namespace whose loopback is not the host's).
Lines are parsed by python-can's own :class:`can.io.CanutilsLogReader`; a partial last
line (the writer's buffer flushed mid-line) waits for its end.  Before the file exists
``recv`` just times out; a file that shrinks (a new run under the same name) is read again
from its start.

This is the minimal version the telemetry needs; the live-view work has its own
``FollowLogBus`` of the same name and signature, which replaces it when merged.
"""

from __future__ import annotations

import io
import logging
import math
import os
import time
from collections import deque
from pathlib import Path
from typing import Any

import can

__all__ = ["FollowLogBus"]

log = logging.getLogger("netsusp.follow")


def _parse(line: str) -> can.Message | None:
    """One candump -L line, as python-can reads it (None if it is not a frame)."""
    try:
        return next(iter(can.io.CanutilsLogReader(io.StringIO(line))), None)
    except (ValueError, IndexError) as exc:
        log.warning("bus.log: skipping a line that is not a frame (%s): %r", exc, line[:80])
        return None


class FollowLogBus(can.BusABC):
    """Frames of a candump -L file as it grows, in file order; sending is refused.

    Parameters
    ----------
    path : str or Path
        The log file; it need not exist yet.
    poll_interval_s : float
        How long ``recv`` sleeps between looks at a file with nothing new [s].
    """

    def __init__(self, path: str | os.PathLike[str], *, poll_interval_s: float = 0.02,
                 **kwargs: Any) -> None:
        self.path = Path(path)
        self.poll_interval_s = float(poll_interval_s)
        self._file: io.TextIOWrapper | None = None
        self._partial = ""
        self._lines: deque[str] = deque()  # whole lines read, not yet parsed
        self.channel_info = f"follow:{self.path}"
        super().__init__(channel=str(self.path), **kwargs)

    @property
    def at_end(self) -> bool:
        """Everything written so far has been read (no whole line waiting)."""
        return not self._lines and self._read_more() == 0

    def _read_more(self) -> int:
        """Read what the file has gained; the number of whole lines it added."""
        if self._file is None:
            try:
                self._file = open(self.path, encoding="ascii", errors="replace")  # noqa: SIM115
            except FileNotFoundError:
                return 0
        chunk = self._file.read(1 << 16)
        if not chunk:
            try:
                if os.stat(self.path).st_size < self._file.tell():  # truncated: a new run
                    self._file.seek(0)
                    self._partial = ""
            except FileNotFoundError:
                pass
            return 0
        lines = (self._partial + chunk).split("\n")
        self._partial = lines.pop()  # "" when the chunk ended a line
        whole = [ln for ln in lines if ln.strip()]
        self._lines.extend(whole)
        return len(whole)

    def _next(self) -> can.Message | None:
        while self._lines or self._read_more():
            msg = _parse(self._lines.popleft())
            if msg is not None:
                return msg
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # no clock read here: a timeout is a number of polls (the nodes' purity rule)
        polls = math.inf if timeout is None else math.ceil(timeout / self.poll_interval_s)
        while True:
            msg = self._next()
            if msg is not None or polls <= 0:
                return msg, False
            polls -= 1
            time.sleep(self.poll_interval_s)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError(f"{self.channel_info}: a followed log is receive-only")

    def shutdown(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        super().shutdown()
