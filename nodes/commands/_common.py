"""What the commands share: the system flags of ``simulate`` and ``design``, the run they
describe, and a progress bar."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from typing import TextIO

from netsusp_core.channels import ChannelModel, check_delay_bound
from netsusp_core.design import DESIGNS
from netsusp_core.errors import NetsuspError
from netsusp_core.loop import RoadInformation
from netsusp_core.plant import MassReading, QuarterCarParameters, discretise
from netsusp_core.road import ISO_8608_CLASSES, RoadParameters, exosystem
from netsusp_core.scenario import load_scenario
from netsusp_core.system import NetworkedSystem, RoadCoupling

__all__ = ["ProgressBar", "Setup", "build_setup", "add_system_flags", "channel_label",
           "SYSTEM_DEFAULTS"]


class ProgressBar:
    """A one-line progress bar with ETA on stderr (a line per update when not a TTY)."""

    def __init__(self, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.stream, self.width = stream, width
        self.t0 = time.monotonic()
        self.tty = stream.isatty()

    def __call__(self, done: int, total: int, label: str) -> None:
        frac = done / total if total else 1.0
        elapsed = time.monotonic() - self.t0
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        filled = round(self.width * frac)
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {done}/{total}"
                f" {elapsed:5.1f}s eta {eta:5.1f}s  {label}")
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120) + ("\n" if done == total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def channel_label(name: str, model: ChannelModel) -> str:
    loss = (f"GE({model.burst.p_good_to_bad:g},{model.burst.p_bad_to_good:g})"
            if model.burst else f"{model.delivery_probability:g}")
    return f"{name}={loss}"


@dataclass(frozen=True)
class Setup:
    """What simulate and design run: from --scenario or from the flags."""

    system: NetworkedSystem
    sc: ChannelModel
    ca: ChannelModel
    n_ticks: int
    controller: str
    seed: int
    name: str  # names the output folder
    road_information: RoadInformation = RoadInformation.PAPER


def build_setup(args: argparse.Namespace) -> Setup:
    """The run the command line describes (--scenario, or the system flags)."""
    given = [f for f in SYSTEM_DEFAULTS if getattr(args, f) is not None]
    if args.scenario and given:
        flags = ", ".join("--" + f.replace("_", "-") for f in given)
        raise NetsuspError(f"--scenario sets the system: {flags} would be ignored; give one or "
                           "the other")
    if args.scenario:
        sc = load_scenario(args.scenario)
        if sc.vehicle is not None:  # these commands run the quarter car's engine
            raise NetsuspError(f"--scenario {args.scenario}: [vehicle]: the full car runs with "
                               "make run (docs/vehicle.md s. 8) or scripts/vehicle_table.py, "
                               "not this command (the quarter car's engine)")
        if args.controller:
            sc = sc.with_controller(args.controller)
        seed = sc.seed if getattr(args, "seed", None) is None else args.seed
        return Setup(sc.system(), sc.sensor_to_controller.model, sc.controller_to_actuator.model,
                      sc.n_ticks, sc.controller, seed, sc.name, sc.road_information)
    for flag, value in SYSTEM_DEFAULTS.items():
        if getattr(args, flag) is None:
            setattr(args, flag, value)
    T = args.T
    params = QuarterCarParameters(mass_reading=MassReading(args.mass_reading))
    road_class = args.road.upper()
    road = RoadParameters(gd0=ISO_8608_CLASSES[road_class] if road_class in ISO_8608_CLASSES
                          else _float("--road", args.road), velocity=args.velocity)
    m_sc, m_ca = check_delay_bound("--msc", args.msc, T), check_delay_bound("--mca", args.mca, T)
    system = NetworkedSystem(discretise(T, params), exosystem(T, road, params), m_sc, m_ca,
                             coupling=RoadCoupling(args.coupling))
    name = (f"road{args.road}-v{args.velocity:g}-T{T:g}-msc{args.msc:g}-mca{args.mca:g}"
            f"-dsc{args.dsc:g}-dca{args.dca:g}-{args.coupling}-{args.mass_reading}"
            f"-{args.duration:g}s")
    return Setup(system, ChannelModel(m_sc, args.dsc), ChannelModel(m_ca, args.dca),
                  max(1, round(args.duration / T)), args.controller or "paper",
                  1 if getattr(args, "seed", None) is None else args.seed, name)


#: The system flags of simulate and design, with their defaults (None: not given).
SYSTEM_DEFAULTS: dict[str, object] = {
    "road": "B", "velocity": 20.0, "T": 0.1, "msc": 0.3, "mca": 0.6, "dsc": 0.87, "dca": 0.90,
    "duration": 20.0, "mass_reading": "weight", "coupling": "zoh",
}


def _float(flag: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise NetsuspError(f"{flag} must be an ISO 8608 class A..H or G_d in m^3, "
                           f"got {text!r}") from None


def add_system_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", help="a scenario TOML file (instead of the flags below)")
    p.add_argument("--road", help="ISO 8608 class A..H or G_d(Omega_0) in m^3 (default B)")
    p.add_argument("--velocity", type=float, help="vehicle speed v0 [m/s] (default 20)")
    p.add_argument("--T", type=float, help="sample period [s] (default 0.1)")
    p.add_argument("--msc", type=float, help="sensor-to-controller delay bound [s] (0.3)")
    p.add_argument("--mca", type=float, help="controller-to-actuator delay bound [s] (0.6)")
    p.add_argument("--dsc", type=float, help="sensor-to-controller delivery probability (0.87)")
    p.add_argument("--dca", type=float, help="controller-to-actuator delivery prob. (0.90)")
    p.add_argument("--controller", choices=list(DESIGNS), default=None,
                   help="the design (default: the scenario's, else paper)")
    p.add_argument("--duration", type=float, help="run length [s] (default 20)")
    p.add_argument("--mass-reading", choices=[m.value for m in MassReading],
                   help="Table 1's masses: weights in N (default) or kilograms")
    p.add_argument("--coupling", choices=[c.value for c in RoadCoupling],
                   help="road between samples: held (zoh, eq. (1), default) or integrated")
