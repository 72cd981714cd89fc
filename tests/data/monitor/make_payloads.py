"""Write faults_demo.jsonl: the MQTT telemetry of one real faults_demo run, one message a line.

Run by hand (``.venv/bin/python tests/data/monitor/make_payloads.py RUN_DIR``) on the folder
of ``netsusp-run --scenario scenarios/faults_demo.toml --transport udp``.  Each line is
``{"topic": "<suffix>", "payload": {...}, "qos": int, "retain": bool}`` in the layout of
docs/monitor.md (the telemetry node's topics).  Where each figure comes from:

* ``tick``: timeseries.csv (states, applied force, road velocity, ``ca_fresh``); the
  sensor-to-controller delivery flag from bus.log (a SENSOR_SAMPLE_RX frame before the next SYNC).
* ``metrics`` every 10 ticks: running RMS of timeseries.csv's SMA/SD/TD/u up to the tick; the
  passive suspension's running RMS from ``passive_prediction`` on the same scenario; the
  losses are the *_TX and *_RX frames counted in bus.log up to the tick's SYNC; the rate
  from the SYNC time stamps of bus.log (10 ticks back).
* ``status/<node>`` every 10 ticks: the plant is ``failsafe`` (NO_COMMAND) while the
  timeseries' actuator_mode is 1 and reports RECOVERING while it is 2; last_seen_s is the
  age of the node's newest NODE_STATUS frame at the tick's SYNC [bus time, s]; ``done``
  at the end.
* ``rejected``, ``faults``: the node reports' totals (plant.json + controller.json,
  injector.json), placed by hand: rejections from the first fail-safe tick on, the fault
  counters once at the end.  ``telemetry`` counters are invented (no broker was involved).
* ``summary`` (retained): metrics.json without the node reports' histograms.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import can
import cantools
import numpy as np

from netsusp_core.prediction import passive_prediction
from netsusp_core.scenario import load_scenario

HERE = Path(__file__).parent
ROOT = HERE.parents[2]
NODES = ("plant", "sensor", "controller", "injector")


def _bus_counts(run: Path) -> list[dict[str, float]]:
    """Per SYNC (tick): cumulative TX/RX counts and the SYNC's time stamp."""
    db = cantools.database.load_file(str(ROOT / "dbc" / "netsusp_fd.dbc"))
    count = dict.fromkeys(("SENSOR_SAMPLE_TX", "SENSOR_SAMPLE_RX", "ACTUATOR_CMD_TX",
                           "ACTUATOR_CMD_RX"), 0)
    seen: dict[str, float] = {}
    ticks: list[dict[str, float]] = []
    with can.LogReader(str(run / "bus.log")) as reader:
        for frame in reader:
            name = db.get_message_by_frame_id(frame.arbitration_id).name
            if name == "SYNC":
                ticks.append({"t": frame.timestamp, **count, **{"seen_" + k: v for k, v in
                                                                 seen.items()}})
            elif name in count:
                count[name] += 1
            elif name.startswith("NODE_STATUS_"):
                seen[name.removeprefix("NODE_STATUS_").lower()] = frame.timestamp
    ticks.append({"t": ticks[-1]["t"], **count, **{"seen_" + k: v for k, v in seen.items()}})
    return ticks


def _running_rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.cumsum(x**2) / np.arange(1, len(x) + 1))


def main(run: Path) -> None:
    rows = list(csv.DictReader((run / "timeseries.csv").open()))
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    metrics = json.loads((run / "metrics.json").read_text())
    reports = {n: json.loads((run / f"{n}.json").read_text()) for n in NODES}
    scenario = load_scenario(ROOT / "scenarios" / "faults_demo.toml")
    passive = passive_prediction(scenario).y[0]
    rms = {"sma_m_s2": _running_rms(col["sma_m_s2"]), "sd_m": _running_rms(col["sd_m"]),
           "td_m": _running_rms(col["td_m"]), "u_N": _running_rms(col["u_applied_n"])}
    # The whole run's running RMS is metrics.json's figure: the data is the run's.
    assert np.isclose(rms["sma_m_s2"][-1], metrics["bus"]["sma"], rtol=1e-6)
    prms = {k: _running_rms(passive[:, i]) for i, k in enumerate(("sma_m_s2", "sd_m", "td_m"))}
    bus = _bus_counts(run)
    rejected: dict[str, int] = {}
    for n in ("plant", "controller"):
        for reason, c in reports[n]["rejected"].items():
            rejected[reason] = rejected.get(reason, 0) + c
    first_failsafe = int(np.argmax(col["actuator_mode"] == 1))
    out: list[dict[str, object]] = []

    def emit(topic: str, payload: object, qos: int = 0, retain: bool = False) -> None:
        out.append({"topic": topic, "payload": payload, "qos": qos, "retain": retain})

    n = len(rows)
    for k in range(n):
        b, nxt = bus[k], bus[k + 1]
        emit("tick", {
            "k": k, "t_s": round(col["t_s"][k], 6),
            "x": {"susp_defl_m": col["x1_m"][k], "tyre_defl_m": col["x2_m"][k],
                  "sprung_vel_m_s": col["x3_m_s"][k], "unsprung_vel_m_s": col["x4_m_s"][k]},
            "force_N": col["u_applied_n"][k], "road_vel_m_s": col["road_velocity_m_s"][k],
            "stamps": {"sensor_to_controller": k, "controller_to_actuator": None},
            "delivered": {"sensor_to_controller": nxt["SENSOR_SAMPLE_RX"] > b["SENSOR_SAMPLE_RX"],
                          "controller_to_actuator": bool(col["ca_fresh"][k])},
        })
        if k % 10 == 9 or k == n - 1:
            back = bus[max(0, k - 10)]
            rate = (k - max(0, k - 10)) / (b["t"] - back["t"]) if b["t"] > back["t"] else 0.0
            emit("metrics", {
                "k": k, "ticks_total": k + 1, "rate_hz": round(rate, 2),
                "rms": {key: float(v[k]) for key, v in rms.items()},
                "passive_rms": {key: float(v[k]) for key, v in prms.items()},
                "losses": {ch: {"sent": int(nxt[tx]), "delivered": int(nxt[rx]),
                                "lost": int(nxt[tx] - nxt[rx])}
                           for ch, tx, rx in (
                               ("sensor_to_controller", "SENSOR_SAMPLE_TX", "SENSOR_SAMPLE_RX"),
                               ("controller_to_actuator", "ACTUATOR_CMD_TX", "ACTUATOR_CMD_RX"))},
                "rejected": rejected if k >= first_failsafe else {},
                "latency_ms": None,
            })
            for node in NODES:
                mode = int(col["actuator_mode"][k])
                state = "failsafe" if node == "plant" and mode == 1 else "running"
                reason = None if node != "plant" or mode == 0 else (
                    "NO_COMMAND" if mode == 1 else "RECOVERING")
                seen = b.get("seen_" + node)
                emit("status/" + node, {
                    "node": node, "state": state, "failsafe_reason": reason, "tick": k,
                    "bus_errors": reports[node]["bus_errors"],
                    "last_seen_s": None if seen is None else round(max(0.0, b["t"] - seen), 4)},
                qos=1)
            emit("telemetry", {"published": len(out) + 1, "dropped": 0, "reconnects": 0,
                               "connected": True}, qos=1)
    for node in NODES:
        emit("status/" + node, {"node": node, "state": "done", "failsafe_reason": None,
                                "tick": reports[node]["ticks"],
                                "bus_errors": reports[node]["bus_errors"],
                                "last_seen_s": round(max(0.0, bus[-1]["t"] - bus[-1]["seen_" + node]), 4)},
             qos=1)
    faults = {f"{ch}_{k}": v for ch, c in reports["injector"]["channels"].items()
              for k, v in c.items()}
    emit("faults", faults, qos=1)
    telemetry = {"published": len(out) + 1, "dropped": 0, "reconnects": 0, "connected": True}
    summary = {k: v for k, v in metrics.items()
               if k not in ("plant", "controller_node", "sensor", "injector")}
    emit("summary", summary | {"telemetry": telemetry}, qos=1, retain=True)
    with (HERE / "faults_demo.jsonl").open("w") as f:
        for line in out:
            f.write(json.dumps(line) + "\n")
    print(f"wrote {len(out)} messages ({n} ticks) to {HERE / 'faults_demo.jsonl'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
