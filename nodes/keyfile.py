"""Key files on disk: the JSON file of a rig's SecOC keys and its trip counter.

A key file holds one 128-bit AES key per sending node and the trip counter of the last
run (the high half of every freshness value, docs/security.md)::

    {"format": "netsusp-keys/1", "trip": 7, "keys": {"plant": "<32 hex digits>", ...}}

It is written with mode 0600 through a temporary file and ``os.replace`` (atomic), and
read with its permissions checked: a file others may write is refused, one others may
read is a warning the caller logs.  :func:`load_keyring` gives a node the
:class:`KeyRing` it needs, :class:`Security` what its codec signs and verifies with (the
protocol takes the keys as they are; the disk, the link-key derivation and the DBC's
analysis of who verifies whom are here).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import stat
import tempfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

import netsusp_dbc
from netsusp_core.errors import SecurityError
from netsusp_core.protocol.records import NodeId
from netsusp_core.protocol.secoc import KEY_BYTES, MAX_BOOT, MAX_TRIP
from netsusp_core.protocol.spec import ProtocolSpec, load_spec

__all__ = ["KEY_FILE_FORMAT", "KEY_NODES", "LINK_LABEL", "aes_cmac", "link_key", "node_name",
           "KeyRing", "Security", "verified_signers", "forwarded_signers", "read_key_file",
           "load_keyring", "write_key_file", "new_key_file", "bump_trip", "claim_trip",
           "ledger_path"]

#: The ``format`` of a key file this version reads and writes.
KEY_FILE_FORMAT = "netsusp-keys/1"
#: The senders a key file holds a key for (the DBC's nodes, lower case).
KEY_NODES = tuple(n.name.lower() for n in NodeId)
LINK_LABEL = b"netsusp-link:"  #: the fixed prefix of the link-key derivation's input


def node_name(node: str | NodeId) -> str:
    """``plant``, ``sensor``, ``controller`` or ``injector`` (SecurityError otherwise)."""
    name = node.name if isinstance(node, NodeId) else str(node)
    if name.lower() not in KEY_NODES:
        raise SecurityError(f"SecOC: node {node!r} is not one of {', '.join(KEY_NODES)}")
    return name.lower()


def _uint(what: str, value: object, limit: int) -> int:
    """``value`` if it is an int in 0..``limit``, else SecurityError naming it."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= limit:
        raise SecurityError(f"{what} must be an int in 0..{limit}, got {value!r}")
    return value


def aes_cmac(key: bytes, message: bytes) -> bytes:
    """AES-CMAC (RFC 4493, NIST SP 800-38B) of ``message``: all 16 bytes.

    >>> aes_cmac(bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c"), b"").hex()  # RFC 4493, 1
    'bb1d6929e95937287fa37d129b756746'
    """
    if len(key) != KEY_BYTES:
        raise SecurityError(f"AES-CMAC: key of {len(key)} bytes, expected {KEY_BYTES}")
    mac = cmac.CMAC(algorithms.AES(key))
    mac.update(message)
    return mac.finalize()


def link_key(sender_key: bytes, forwarder: str | NodeId) -> bytes:
    """The 16-byte link key of a sender and the node that forwards its frames:
    ``AES-CMAC(K_sender, b"netsusp-link:" || forwarder's key-file name)``.

    One block of a KDF in counter mode with AES-CMAC as the PRF (NIST SP 800-108r1),
    without counter and length fields; why that is safe: docs/security.md, *The hop MAC*.

    >>> link_key(bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c"), "injector").hex()
    'bb34e64cc3c822102ee19d7b767f2f7c'
    """
    return aes_cmac(sender_key, LINK_LABEL + node_name(forwarder).encode("ascii"))


def forwarded_signers(spec: ProtocolSpec, node: str | NodeId) -> frozenset[str]:
    """The senders whose frames ``node`` forwards with a hop tag: the link keys it needs
    (the injector: sensor and controller; nobody else: none)."""
    name = node_name(node).upper()
    return frozenset(m.secoc.signer.lower() for m in spec.messages.values()
                     if m.secoc is not None and m.secoc.forwarder == name)


def verified_signers(spec: ProtocolSpec, node: str | NodeId) -> frozenset[str]:
    """The nodes whose tags ``node`` verifies: the signers of the messages the DBC names it
    a receiver of and, for an RX identity, the forwarder (whose key makes its hop tag);
    none for the forwarder (the injector is the network: it holds no key but its own and
    checks the hop tags of what it forwards, with link keys)."""
    name = node_name(node).upper()
    if name in spec.forwarders:
        return frozenset()
    out = set()
    for m in spec.messages.values():
        if m.secoc is not None and name in m.db.receivers:
            out.add(m.secoc.signer.lower())
            if m.secoc.rx and m.secoc.forwarder:  # its hop tag is the forwarder's own
                out.add(m.secoc.forwarder.lower())
    out.discard(name.lower())
    return frozenset(out)


@dataclass(frozen=True)
class KeyRing:
    """The keys one node holds and the run's trip counter.

    Parameters
    ----------
    trip : int
        The trip counter of the run (0 .. 2**32 - 1), the high half of every freshness value.
    keys : mapping of str to bytes
        16-byte AES keys by node name (``plant``, ``sensor``, ``controller``, ``injector``).
    warnings : tuple of str
        What the key-file reader noticed but did not refuse, for the node to log.
    link_keys : mapping of (str, str) to bytes
        Derived link keys by (sender, forwarder): what a forwarder holds instead of the
        senders' keys (a ring with a sender's key derives them: :meth:`link_key`).
    """

    trip: int
    keys: Mapping[str, bytes]
    warnings: tuple[str, ...] = field(default=())
    link_keys: Mapping[tuple[str, str], bytes] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _uint("KeyRing: trip", self.trip, MAX_TRIP)
        keys, links = {}, {}
        for name, key in self.keys.items():
            if len(key) != KEY_BYTES:
                raise SecurityError(f"KeyRing: key of {name!r} has {len(key)} bytes, expected "
                                    f"{KEY_BYTES}")
            keys[node_name(name)] = bytes(key)
        for pair, key in self.link_keys.items():
            if not isinstance(pair, tuple) or len(pair) != 2:
                raise SecurityError(f"KeyRing: link key index {pair!r}: a (sender, forwarder) "
                                    "pair expected")
            if len(key) != KEY_BYTES:
                raise SecurityError(f"KeyRing: link key {pair[0]} -> {pair[1]} has {len(key)} "
                                    f"bytes, expected {KEY_BYTES}")
            links[node_name(pair[0]), node_name(pair[1])] = bytes(key)
        object.__setattr__(self, "keys", keys)
        object.__setattr__(self, "link_keys", links)

    def __repr__(self) -> str:  # never the key material
        links = sorted(f"{s}->{f}" for s, f in self.link_keys)
        return (f"KeyRing(trip={self.trip}, nodes={sorted(self.keys)}"
                + (f", links={links})" if links else ")"))

    @classmethod
    def for_node(cls, trip: int, keys: Mapping[str, bytes], node: str | NodeId,
                 dbc_path: str | os.PathLike[str] | None = None, *, source: str = "keys",
                 warnings: tuple[str, ...] = ()) -> KeyRing:
        """What ``node`` keeps of ``keys`` (by default for the FD DBC): its own key, the
        keys of the senders it verifies and, for a forwarder, the link keys of those it
        forwards (derived here, their keys dropped); SecurityError naming ``source``."""
        name = node_name(node)
        spec = load_spec(dbc_path if dbc_path is not None else netsusp_dbc.path("fd"))
        needed = {name, *verified_signers(spec, name)}
        linked = forwarded_signers(spec, name) - needed
        missing = sorted((needed | linked) - set(keys))
        if missing:
            what = (f"the keys of {', '.join(sorted(needed))}" + (
                f" and the link keys of {', '.join(sorted(linked))}" if linked else ""))
            raise SecurityError(f"{source}: keys.{missing[0]} is missing (node {name} needs "
                                f"{what})")
        return cls(trip, {n: keys[n] for n in sorted(needed)}, warnings,
                   {(s, name): link_key(keys[s], name) for s in sorted(linked)})

    def key(self, node: str | NodeId) -> bytes:
        """The key of ``node`` (SecurityError if this ring does not hold it)."""
        name = node_name(node)
        if name not in self.keys:
            raise SecurityError(f"KeyRing: no key for {name} (this ring holds "
                                f"{', '.join(sorted(self.keys)) or 'none'})")
        return self.keys[name]

    def link_key(self, sender: str | NodeId, forwarder: str | NodeId) -> bytes:
        """The link key of ``sender`` -> ``forwarder``: held, or derived from the sender's
        key if this ring holds it (SecurityError otherwise)."""
        pair = (node_name(sender), node_name(forwarder))
        if pair in self.link_keys:
            return self.link_keys[pair]
        if pair[0] in self.keys:
            return link_key(self.keys[pair[0]], pair[1])
        raise SecurityError(f"KeyRing: no link key {pair[0]} -> {pair[1]} and no key of "
                            f"{pair[0]} to derive it (this ring holds "
                            f"{', '.join(sorted(self.keys)) or 'no keys'})")


@dataclass(frozen=True)
class Security:
    """What a node's :class:`~netsusp_core.protocol.Codec` signs and verifies with
    (:class:`netsusp_core.protocol.secoc.Credentials`).

    Parameters
    ----------
    keyring : KeyRing
        The node's keys (:func:`load_keyring`); it must hold its own.
    node : str or NodeId
        Which node the codec is: it signs as that node (``plant`` ... ``injector``).
    trip : int, optional
        The run's trip counter, 0 .. 2**32 - 1 (default: the key ring's).
    boot : int
        The node's boot counter within the trip, 0 .. 15: a node restarted within a run
        uses its last boot + 1, so its receivers reset their freshness state for it.
    """

    keyring: KeyRing
    node: str | NodeId
    trip: int | None = None
    boot: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "node", node_name(self.node))
        trip = self.keyring.trip if self.trip is None else self.trip
        _uint("freshness: trip", trip, MAX_TRIP)
        _uint("freshness: boot", self.boot, MAX_BOOT)
        object.__setattr__(self, "trip", trip)
        if self.node_name not in self.keyring.keys:
            raise SecurityError(f"Security: the key ring holds no key of {self.node_name} "
                                "(it must be able to sign its own frames)")

    @property
    def node_name(self) -> str:
        """The node as the key file names it (``plant`` ...)."""
        return str(self.node)

    def key(self, node: str) -> bytes | None:
        """The key of ``node`` if the ring holds it."""
        return self.keyring.keys.get(node.lower())

    def link_key(self, sender: str, forwarder: str) -> bytes | None:
        """The link key of ``sender`` -> ``forwarder`` if the ring holds or can derive it."""
        try:
            return self.keyring.link_key(sender, forwarder)
        except SecurityError:
            return None


def _check_permissions(path: Path, mode: int) -> tuple[str, ...]:
    if mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise SecurityError(f"key file {path}: mode {stat.S_IMODE(mode):04o} lets others write "
                            "it (at most 0600): chmod 600 it or make a new one (netsusp keygen)")
    if stat.S_IMODE(mode) & ~0o600:
        return (f"key file {path}: mode {stat.S_IMODE(mode):04o} is wider than 0600 (others "
                "may read the keys): chmod 600 it",)
    return ()


def _parse(text: str, where: str) -> tuple[int, dict[str, bytes]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SecurityError(f"{where}: not JSON: {exc.msg} at line {exc.lineno} column "
                            f"{exc.colno}") from None
    if not isinstance(data, dict):
        raise SecurityError(f"{where}: a JSON object expected, got {type(data).__name__}")
    if data.get("format") != KEY_FILE_FORMAT:
        raise SecurityError(f"{where}: format {data.get('format')!r}, expected "
                            f"{KEY_FILE_FORMAT!r}")
    trip = data.get("trip")
    if isinstance(trip, bool) or not isinstance(trip, int) or not 0 <= trip <= MAX_TRIP:
        raise SecurityError(f"{where}: trip must be an integer in 0..{MAX_TRIP}, got {trip!r}")
    keys = data.get("keys")
    if not isinstance(keys, dict):
        raise SecurityError(f"{where}: keys must be an object of node: 32 hex digits, got "
                            f"{type(keys).__name__}")
    out = {}
    for name, value in keys.items():
        if name not in KEY_NODES:
            raise SecurityError(f"{where}: keys.{name}: not a node (expected "
                                f"{', '.join(KEY_NODES)})")
        try:
            key = bytes.fromhex(value) if isinstance(value, str) else None
        except ValueError:
            key = None
        if key is None or len(value) != 2 * KEY_BYTES:
            length = len(value) if isinstance(value, str) else type(value).__name__
            raise SecurityError(f"{where}: keys.{name}: {2 * KEY_BYTES} hex digits (128 bits) "
                                f"expected, got {length}")
        out[name] = key
    return trip, out


def read_key_file(path: str | os.PathLike[str]) -> tuple[int, dict[str, bytes], tuple[str, ...]]:
    """(trip, key per node, warnings) of a key file, every key checked.

    SecurityError for a missing or unreadable file, bad JSON, another format, a trip
    outside 32 bits, a key that is not 32 hex digits, or a file others may write;
    a file others may read is a warning (the caller logs it).
    """
    p = Path(path)
    try:
        with p.open("r", encoding="utf-8") as f:
            warnings = _check_permissions(p, os.fstat(f.fileno()).st_mode)
            text = f.read()
    except FileNotFoundError:
        raise SecurityError(f"key file {p}: not found (make one: netsusp keygen --out {p})"
                            ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SecurityError(f"key file {p}: cannot read it: {exc}") from None
    trip, keys = _parse(text, f"key file {p}")
    return trip, keys, warnings


def load_keyring(path: str | os.PathLike[str], node: str | NodeId,
                 dbc_path: str | os.PathLike[str] | None = None) -> KeyRing:
    """The key ring of ``node`` from a key file: its own key and the keys of the senders
    it verifies (:func:`~netsusp_core.protocol.secoc.verified_signers`, from the DBC's
    receivers; default the CAN FD DBC); every other key is dropped.

    SecurityError as :func:`read_key_file`, or when a key the node needs is missing.
    """
    trip, keys, warnings = read_key_file(path)
    return KeyRing.for_node(trip, keys, node, dbc_path, source=f"key file {path}",
                            warnings=warnings)


def _key_file_text(trip: int, keys: Mapping[str, bytes]) -> str:
    data: dict[str, Any] = {"format": KEY_FILE_FORMAT, "trip": trip,
                            "keys": {n: keys[n].hex() for n in KEY_NODES if n in keys}}
    return json.dumps(data, indent=2) + "\n"


def _write_private(path: Path, text: str, *, replace: bool) -> None:
    """Write ``text`` to ``path`` with mode 0600: through a temporary file in the same
    folder and ``os.replace`` (atomic), or, without ``replace``, only if it does not
    exist."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    if not replace:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            raise SecurityError(f"key file {path}: exists; not overwritten (--force replaces "
                                "it, and every node then needs the new one)") from None
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            os.fchmod(f.fileno(), 0o600)
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        return
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            os.fchmod(f.fileno(), 0o600)
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_key_file(path: str | os.PathLike[str], trip: int, keys: Mapping[str, bytes], *,
                   force: bool = False) -> Path:
    """Write a key file (mode 0600; SecurityError if it exists and not ``force``)."""
    ring = KeyRing(trip, keys)  # checks trip and key lengths
    p = Path(path)
    _write_private(p, _key_file_text(ring.trip, ring.keys), replace=force)
    ledger_path(p).unlink(missing_ok=True)  # new keys: no trip of theirs is used yet
    return p


def new_key_file(path: str | os.PathLike[str], token_bytes: Callable[[int], bytes], *,
                 force: bool = False, trip: int = 0) -> Path:
    """A key file with a fresh 128-bit key per node from ``token_bytes(16)`` (the CLI
    passes :func:`secrets.token_bytes`; a test a deterministic source)."""
    keys = {}
    for name in KEY_NODES:
        key = token_bytes(KEY_BYTES)
        if not isinstance(key, bytes) or len(key) != KEY_BYTES:
            raise SecurityError(f"keygen: the key source gave {key!r:.40}, expected "
                                f"{KEY_BYTES} bytes")
        keys[name] = key
    if len(set(keys.values())) != len(keys):
        raise SecurityError("keygen: the key source gave the same key twice")
    return write_key_file(path, trip, keys, force=force)


@contextlib.contextmanager
def _locked(path: str | os.PathLike[str]) -> Iterator[None]:
    """Hold the key file's lock (``<file>.lock``, an exclusive ``flock``): every change of
    the trip and of its ledger is a read-modify-write that must not interleave.  Where the
    file system has no ``flock`` (some 9p mounts), ``mkdir <file>.lockdir`` (atomic
    everywhere) is the lock instead."""
    lock = Path(f"{path}.lock")
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o600)
    except OSError as exc:
        raise SecurityError(f"key file {path}: cannot create its lock {lock} ({exc.strerror}): "
                            "the key file's folder must be writable (the trip ledger lives "
                            "beside it)") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            with _lock_dir(Path(f"{path}.lockdir")):
                yield
            return
        yield
    finally:
        os.close(fd)  # releases the flock


@contextlib.contextmanager
def _lock_dir(lock: Path, waits: int = 2000) -> Iterator[None]:
    for _ in range(waits):  # 10 s at most: the critical sections take milliseconds
        try:
            lock.mkdir(mode=0o700)
            break
        except FileExistsError:
            select.select([], [], [], 0.005)  # a bound on a wait, no clock read
    else:
        raise SecurityError(f"{lock}: held for 10 s (a process died holding it?): remove it")
    try:
        yield
    finally:
        lock.rmdir()


def bump_trip(path: str | os.PathLike[str]) -> int:
    """Add one to the trip counter of a key file, atomically (under its lock, through a
    temporary file and ``os.replace``); the new trip.  The launcher does this once per run,
    so no frame of an earlier run authenticates in this one (``netsusp keygen --bump``
    before starting nodes by hand).  SecurityError as :func:`read_key_file`, or when the
    trip would pass 2**32 - 1 (make new keys then)."""
    with _locked(path):
        trip, keys, _ = read_key_file(path)
        if trip >= MAX_TRIP:
            raise SecurityError(f"key file {path}: trip {trip} is the last one (2**32 - 1): "
                                "make new keys (netsusp keygen --force)")
        _write_private(Path(path), _key_file_text(trip + 1, keys), replace=True)
        return trip + 1


def ledger_path(path: str | os.PathLike[str]) -> Path:
    """The trip ledger beside a key file: ``<file>.trips`` (JSON, mode 0600)."""
    return Path(f"{path}.trips")


def claim_trip(path: str | os.PathLike[str], trip: int, node: str, boot: int) -> None:
    """Record that ``node`` signs as (``trip``, ``boot``) from now on; SecurityError, one
    line, if it did before.

    The freshness of a frame is trip | boot | counter and every node's counters start at
    0 each boot: a second run that signed as the same (trip, boot) would repeat freshness
    values, and a frame recorded in the first would authenticate in the second.  So each
    node claims its (trip, boot) in the ledger beside the key file, under the key file's
    lock, before it sends anything: the launcher bumps the trip once per run (a restarted
    node takes the next boot), and nodes started by hand on a used trip refuse to start.
    """
    ledger = ledger_path(path)
    with _locked(path):
        try:
            used = json.loads(ledger.read_text(encoding="utf-8"))
        except FileNotFoundError:
            used = {}
        except (OSError, ValueError) as exc:
            raise SecurityError(f"trip ledger {ledger}: cannot read it ({exc}): remove it "
                                "only together with new keys (netsusp keygen --force)") from None
        boots = used.setdefault(str(trip), {}).setdefault(node, [])
        if boot in boots:
            raise SecurityError(f"key file {path}: trip {trip} boot {boot} was already used "
                                f"by the {node} (its freshness would repeat): start the run "
                                f"with netsusp-run, or first netsusp keygen --bump --out {path}")
        boots.append(boot)
        try:
            _write_private(ledger, json.dumps(used, indent=1, sort_keys=True) + "\n",
                           replace=True)
        except OSError as exc:
            raise SecurityError(f"trip ledger {ledger}: cannot write it ({exc.strerror}): "
                                "the key file's folder must be writable") from None
