"""The netsusp wire protocol: DBC-defined frames, typed records, AUTOSAR E2E Profile 11,
and SecOC-style authentication of the CAN FD frames.

Everything on the bus is defined in ``dbc/netsusp.dbc`` (and ``dbc/netsusp_fd.dbc``,
derived from it) and encoded and decoded with cantools (loaded once, strict); nothing
here opens a bus.  :class:`Codec`, :class:`SampleAssembler`, :class:`Security` and
:class:`KeyRing`, :func:`dbc_wire` (the wire's rounding), :func:`bus_load`.
"""

from .busload import (
    BUS_SEGMENTS,
    GATEWAY_NODE,
    BusLoad,
    FdFrameBits,
    Topology,
    bus_load,
    fd_frame_bits,
    frame_bits,
    frame_time_s,
    message_buses,
    message_frame_time_s,
    message_nodes,
    message_rate_per_s,
    topology_load,
)
from .codec import (
    RECORD_FIELDS,
    SAMPLE_LAYOUTS,
    Codec,
    DecodeResult,
    Rejection,
    SampleAssembler,
    sample_frames,
)
from .e2e import E2EChecker, E2ECounters, E2EProtector, E2EStatus, crc8_sae_j1850, p11_crc, p11_seed
from .quantise import dbc_wire, force_quantiser, sample_quantiser, signal_quantiser
from .records import (
                  ActuatorCommand,
                  EncodableRecord,
                  FailSafeReason,
                  FaultChannel,
                  FaultStats,
                  Identity,
                  NodeId,
                  NodeState,
                  NodeStatus,
                  PlantTruth,
                  Record,
                  SamplePart,
                  SensorSample,
                  SyncRecord,
)
from .secoc import (
    KEY_FILE_FORMAT,
    REPLAY_WINDOW,
    FreshnessWindow,
    KeyRing,
    Security,
    aes_cmac,
    authenticator,
    bump_trip,
    forwarded_signers,
    link_key,
    new_key_file,
    read_key_file,
    verified_signers,
    write_key_file,
)
from .spec import (
    DBC_FILES,
    MessageSpec,
    ProtocolSpec,
    SecOCSpec,
    SignalSpec,
    default_dbc_path,
    load_spec,
)
from .stamp import STAMP_BITS, unwrap_stamp, wrap_stamp
from .timing import (
    MessageTiming,
    ResponseTime,
    release_triggers,
    response_times,
    topology_message_timings,
    topology_response_times,
)

__all__ = [
    "RECORD_FIELDS", "SAMPLE_LAYOUTS", "STAMP_BITS", "ActuatorCommand", "BusLoad", "Codec",
    "DBC_FILES", "DecodeResult", "E2EChecker", "E2ECounters", "E2EProtector", "E2EStatus",
    "EncodableRecord", "FailSafeReason", "FaultChannel", "FaultStats", "Identity", "MessageSpec", "NodeId",
    "NodeState", "NodeStatus", "PlantTruth", "ProtocolSpec", "Record", "Rejection",
    "SampleAssembler", "SamplePart", "SensorSample", "SignalSpec",
    "SyncRecord", "bus_load", "crc8_sae_j1850", "dbc_wire", "default_dbc_path",
    "force_quantiser", "frame_bits", "load_spec", "sample_frames", "p11_crc", "p11_seed",
    "sample_quantiser", "signal_quantiser", "unwrap_stamp", "wrap_stamp",
    "BUS_SEGMENTS", "GATEWAY_NODE", "FdFrameBits", "MessageTiming", "ResponseTime", "Topology",
    "fd_frame_bits", "frame_time_s", "message_buses", "message_frame_time_s", "message_nodes",
    "message_rate_per_s", "release_triggers", "response_times", "topology_load",
    "topology_message_timings", "topology_response_times",
    "KEY_FILE_FORMAT", "REPLAY_WINDOW", "FreshnessWindow", "KeyRing", "SecOCSpec", "Security",
    "aes_cmac", "authenticator", "bump_trip", "forwarded_signers", "link_key", "new_key_file",
    "read_key_file", "verified_signers", "write_key_file",
]
