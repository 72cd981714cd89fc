"""Derive dbc/netsusp_vehicle_fd.dbc (the full car's loop frames) from dbc/netsusp_fd.dbc.

    python scripts/make_vehicle_dbc.py [--check]

``dbc/netsusp_fd.dbc`` stays the one place where signals are defined; the vehicle DBC
takes the quarter car's per-tick loop messages from it and only copies them per corner:

* SYNC once (the plant's tick, for the whole car), ID 0x010 as in the quarter car;
* per corner c in FL, FR, RL, RR: PLANT_TRUTH_c, SENSOR_SAMPLE_c_TX/_RX and
  ACTUATOR_CMD_c_TX/_RX, each with the layout, length, senders and receivers of the
  quarter car's message (the forward: the injector sends the ``_RX`` twin);
* the IDs are the "rate-monotonic" assignment of :mod:`netsusp_core.canbus.vehicle_bus`
  (the quarter car's ID order of roles, corners FL, FR, RL, RR within a role, on the slots
  0x021 + 4 r); other assignments renumber the same frames at run time;
* E2EDataId: the quarter car's + 0x100 (c + 1) (one per logical message), SecOCDataId:
  the frame's own ID (one per identity), as the FD DBC's rule;
* the cyclic messages (NODE_STATUS_*, FAULT_STATS) once, as in the quarter car (IDs
  0x701 .. 0x780, below every loop frame and every other ECU's): the nodes' heartbeats and
  the injector's barrier of a live run (docs/nodes.md, *The full car*).  The bus study
  leaves them out (:func:`~netsusp_core.canbus.vehicle_bus.vehicle_spec`: the loop's
  frames against the other ECUs' traffic).

``--check`` exits 1 if the file on disk differs from what this script writes
(tests/test_vehicle_bus.py runs it).
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Any

import cantools
from cantools.database.can import Message
from cantools.database.can.formats.dbc import DbcAttribute

ROOT = Path(__file__).resolve().parent.parent
FD = ROOT / "dbc" / "netsusp_fd.dbc"
VEHICLE = ROOT / "dbc" / "netsusp_vehicle_fd.dbc"
sys.path.insert(0, str(ROOT))
from netsusp_core.canbus.vehicle_bus import (  # noqa: E402  (the repo's, not an installed one)
    CORNER_ROLES,
    SYNC_NAME,
    corner_message,
    priority_ids,
)
from netsusp_core.vehicle import CORNERS  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_fd_dbc import write_or_check  # noqa: E402  (the quarter car's FD DBC's script)


def _copy(template: Any, name: str, frame_id: int, data_id_offset: int, corner: str) -> Message:
    msg: Message = copy.deepcopy(template)
    msg.name, msg.frame_id = name, frame_id
    attrs = msg.dbc.attributes  # type: ignore[union-attr]
    e2e = attrs["E2EDataId"]
    attrs["E2EDataId"] = DbcAttribute(int(e2e.value) + data_id_offset, e2e.definition)
    secoc = attrs["SecOCDataId"]
    attrs["SecOCDataId"] = DbcAttribute(frame_id, secoc.definition)
    if corner:
        msg.comment = f"Corner {corner}: {template.name} of netsusp_fd.dbc. " + (
            template.comment or "")
    return msg


def build() -> str:
    """The vehicle DBC's text."""
    db = cantools.database.load_file(str(FD), database_format="dbc", strict=True)
    ids = priority_ids("rate-monotonic")
    messages = [_copy(db.get_message_by_name(SYNC_NAME), SYNC_NAME, ids[SYNC_NAME], 0, "")]
    for c, corner in enumerate(CORNERS):
        for role in CORNER_ROLES:
            name = corner_message(role, corner)
            messages.append(_copy(db.get_message_by_name(role), name, ids[name],
                                  0x100 * (c + 1), corner))
    for m in db.messages:  # the nodes' heartbeats and the injector's FAULT_STATS, as they are
        if m.name.startswith("NODE_STATUS_") or m.name == "FAULT_STATS":
            messages.append(_copy(m, m.name, m.frame_id, 0, ""))
    messages.sort(key=lambda m: m.frame_id)
    out = cantools.database.Database(messages=messages, nodes=db.nodes, version=db.version,
                                     dbc_specifics=copy.deepcopy(db.dbc), strict=True)
    return out.as_dbc_string().replace("\r\n", "\n")  # cantools writes CRLF; the repo keeps LF


def main(argv: list[str]) -> int:
    return write_or_check(VEHICLE, build(), argv, "make_vehicle_dbc.py")


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
