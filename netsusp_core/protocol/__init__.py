"""The netsusp wire protocol: DBC-defined frames, typed records, AUTOSAR E2E Profile 11.

Everything that crosses the bus is defined in ``dbc/netsusp.dbc`` and encoded
and decoded through it (cantools, loaded once, strict; or the fast path
generated from it at load time). Nothing here opens a bus; frames are
python-can :class:`can.Message` objects.

Main entry points
-----------------
:class:`Codec`
    ``encode(record, identity=...)``, ``decode(msg)``, ``forward(msg)``.
:class:`SampleAssembler`
    Joins SENSOR_STATE / PLANT_TRUTH parts into whole samples.
:func:`unwrap_stamp`
    16-bit stamps back to full ticks.
:func:`state_quantiser`, :func:`force_quantiser`, :func:`road_quantiser`
    The wire's rounding as vectorised numpy functions.
:func:`quantisation_table`, :func:`bus_load`
    Figures for the documentation.
"""

from .busload import BusLoad, bus_load, frame_bits
from .codec import (
    PLANT_TRUTH_PARTS,
    SENSOR_STATE_PARTS,
    Codec,
    DecodeResult,
    FrameError,
    SampleAssembler,
)
from .e2e import (
    DEFAULT_MAX_DELTA_COUNTER,
    E2EChecker,
    E2ECounters,
    E2EProtector,
    E2EStatus,
    crc8_sae_j1850,
    p11_crc,
    p11_protect,
    p11_seed,
)
from .quantise import (
    Quantiser,
    SignalQuantisation,
    force_quantiser,
    plant_truth_quantiser,
    quantisation_table,
    road_quantiser,
    signal_quantiser,
    state_quantiser,
)
from .records import (
    ActuatorCommand,
    EncodableRecord,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    PlantTruthPart,
    Record,
    RoadSample,
    SensorState,
    SensorStatePart,
    SyncRecord,
)
from .spec import MessageSpec, ProtocolSpec, SignalSpec, default_dbc_path, load_spec
from .stamp import STAMP_BITS, unwrap_stamp, wrap_stamp

__all__ = [
    "ActuatorCommand",
    "BusLoad",
    "Codec",
    "DEFAULT_MAX_DELTA_COUNTER",
    "DecodeResult",
    "E2EChecker",
    "E2ECounters",
    "E2EProtector",
    "E2EStatus",
    "EncodableRecord",
    "FaultChannel",
    "FaultStats",
    "FrameError",
    "Identity",
    "MessageSpec",
    "NodeId",
    "NodeState",
    "NodeStatus",
    "PLANT_TRUTH_PARTS",
    "PlantTruth",
    "PlantTruthPart",
    "ProtocolSpec",
    "Quantiser",
    "Record",
    "RoadSample",
    "SENSOR_STATE_PARTS",
    "STAMP_BITS",
    "SampleAssembler",
    "SensorState",
    "SensorStatePart",
    "SignalQuantisation",
    "SignalSpec",
    "SyncRecord",
    "bus_load",
    "crc8_sae_j1850",
    "default_dbc_path",
    "force_quantiser",
    "frame_bits",
    "load_spec",
    "p11_crc",
    "p11_protect",
    "p11_seed",
    "plant_truth_quantiser",
    "quantisation_table",
    "road_quantiser",
    "signal_quantiser",
    "state_quantiser",
    "unwrap_stamp",
    "wrap_stamp",
]
