"""rosbag2 bags with rosbags (no rclpy): the type store, writing, reading and summaries.

Bags use the standard rosbag2 layout (a directory with metadata.yaml and one MCAP or
sqlite3 file) that ``ros2 bag`` and Foxglove open. The type store is rosbags' Jazzy store
plus the project's messages (bifocal_reid_msgs), so bags carry their definitions and
RIHS01 hashes. An MCAP file cut off by a killed recorder or an interrupted copy is read up
to the damage (``BagReader.damage`` says where); a damaged sqlite3 file is an error.
"""
from __future__ import annotations

import functools

import apsw
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from rosbags.interfaces import Nodetype
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from bifocal_reid_ros.bags.mcap_scan import McapScan, scan_mcap

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}
PROJECT_PACKAGE = "bifocal_reid_msgs"
_REPO_MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"


class BagError(RuntimeError):
    """A bag that cannot be written or read; the message names the file or topic."""


def _share_msg_dir(package: str) -> Path | None:
    try:
        from ament_index_python.packages import get_package_share_directory
        folder = Path(get_package_share_directory(package)) / "msg"
    except (ImportError, LookupError, OSError):  # no ament index, or package not installed
        return None
    return folder if folder.is_dir() else None


def _package_types(package: str, folder: Path) -> dict:
    types = {}
    for path in sorted(folder.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    return types


@functools.cache
def typestore():
    """Return rosbags' ROS 2 Jazzy type store with bifocal_reid_msgs registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    # The installed share directory is what the running nodes were built from; the source
    # tree serves checkouts without an ament index.
    store.register(_package_types(PROJECT_PACKAGE, _share_msg_dir(PROJECT_PACKAGE) or _REPO_MSG_DIR))
    return store


def _nested_types(msgtype: str) -> Iterator[str]:
    for _, (kind, detail) in typestore().fielddefs[msgtype][1]:
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            kind, detail = detail[0]
        if kind == Nodetype.NAME:
            yield detail


def ensure_type(msgtype: str) -> None:
    """Make ``msgtype`` and its field types known, registering installed packages' .msg files."""
    store, pending, seen = typestore(), [msgtype], set()
    while pending:
        name = pending.pop()
        if name in seen:
            continue
        seen.add(name)
        if name not in store.fielddefs:
            package = name.split("/")[0]
            folder = _share_msg_dir(package)
            types = _package_types(package, folder) if folder else {}
            if name not in types:
                raise BagError(f"message type {name} is unknown: not in the rosbags Jazzy type store "
                               f"and no share/{package}/msg/{name.rsplit('/', 1)[-1]}.msg installed")
            store.register({k: v for k, v in types.items() if k not in store.fielddefs})
        pending.extend(_nested_types(name))


def deserialize(rawdata: bytes, msgtype: str):
    """Decode CDR ``rawdata`` of ``msgtype`` into a rosbags message (dataclass)."""
    try:
        return typestore().deserialize_cdr(rawdata, msgtype)
    except KeyError:
        raise BagError(f"message type {msgtype} is not registered (read its bag first or ensure_type)") from None


def serialize(message, msgtype: str) -> bytes:
    """CDR bytes of a rosbags message of ``msgtype``."""
    return bytes(typestore().serialize_cdr(message, msgtype))


class BagWriter:
    """A new bag at ``path``; topics are added before their first message, close() writes metadata."""

    def __init__(self, path, storage: str = "mcap"):
        if storage not in STORAGES:
            raise BagError(f"storage '{storage}' is not one of {', '.join(STORAGES)}")
        self.path = Path(path)
        self._connections = {}
        self.counts: dict[str, int] = {}
        try:
            self._writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=STORAGES[storage])
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(f"cannot create bag {self.path}: {err}") from None

    def add_topic(self, topic: str, msgtype: str, qos=()) -> None:
        """Declare ``topic`` of ``msgtype``; ``qos`` is a list of rosbags Qos offered by publishers."""
        if topic in self._connections:
            if self._connections[topic].msgtype != msgtype:
                raise BagError(f"topic {topic} is {self._connections[topic].msgtype} in {self.path}, "
                               f"not {msgtype}")
            return
        ensure_type(msgtype)
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(), offered_qos_profiles=list(qos))
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data) -> None:
        """Append a message: CDR bytes, or a rosbags message of the topic's type."""
        connection = self._connections[topic]
        if not isinstance(data, (bytes, bytearray, memoryview)):
            data = serialize(data, connection.msgtype)
        self._writer.write(connection, int(timestamp_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Close the bag (nothing when already closed)."""
        if self._writer.storage is not None:
            self._writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_bag(path, messages: Iterable, storage: str = "mcap") -> dict[str, int]:
    """Write ``(topic, msgtype, timestamp_ns, cdr bytes or rosbags message)`` items; returns counts."""
    with BagWriter(path, storage) as bag:
        for topic, msgtype, timestamp_ns, data in messages:
            bag.add_topic(topic, msgtype)
            bag.write(topic, timestamp_ns, data)
        return dict(bag.counts)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: name, type, message count, type hash and the offered QoS profiles."""

    name: str
    msgtype: str
    count: int
    type_hash: str
    qos: tuple   # rosbags Qos profiles offered by the recorded publishers


def _storage_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    return sorted(p for p in path.iterdir() if p.suffix in _SUFFIXES)


class BagReader:
    """An existing bag (directory or a single .mcap/.db3 file): summary and messages in time order."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"bag {self.path} does not exist")
        self.damage: str | None = None
        self._scans: list[McapScan] = []
        self._reader = None
        files = _storage_files(self.path)
        if not files:
            raise BagError(f"{self.path} holds no .mcap or .db3 file")
        self.storage = _SUFFIXES.get(files[0].suffix, "?")
        # A recorder that was killed leaves no metadata.yaml: its storage file is read directly.
        target = self.path if self.path.is_file() or (self.path / "metadata.yaml").exists() else files[0]
        try:
            self._reader = Reader(target)
            self._reader.open()
        except (ReaderError, apsw.Error, OSError) as err:
            self._reader = None
            if self.storage != "mcap":
                raise BagError(f"cannot read {', '.join(map(str, files))}: {err}") from None
            self._salvage(files, err)
        self._register_types()

    def _salvage(self, files, err) -> None:
        self._scans = [scan_mcap(f) for f in files]
        reasons = [s.damage for s in self._scans if s.damage]
        self.damage = "; ".join(reasons) or f"{self.path}: {err}"
        if not any(s.messages for s in self._scans):
            raise BagError(f"{self.damage}; nothing readable") from None

    def _connections(self):
        """(topic, msgtype, msgdef format, msgdef text, hash, qos, count) per connection."""
        if self._reader is not None:
            for c in self._reader.connections:
                yield (c.topic, c.msgtype, c.msgdef.format.name, c.msgdef.data, c.digest,
                       tuple(c.ext.offered_qos_profiles), c.msgcount)
            return
        for scan in self._scans:
            counts = {}
            for m in scan.messages:
                counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
            for cid, (topic, sid) in scan.channels.items():
                name, encoding, text = scan.schemas.get(sid, ("", "", ""))
                fmt = {"ros2msg": "MSG", "ros2idl": "IDL"}.get(encoding, "NONE")
                yield topic, name, fmt, text, "", (), counts.get(cid, 0)

    def _register_types(self) -> None:
        """Types the store lacks are taken from the definitions stored in the bag."""
        store = typestore()
        for _, msgtype, fmt, text, *_ in self._connections():
            if msgtype in store.fielddefs or fmt == "NONE":
                continue
            parse = get_types_from_msg if fmt == "MSG" else get_types_from_idl
            try:
                types = parse(text, msgtype) if fmt == "MSG" else parse(text)
                store.register({k: v for k, v in types.items() if k not in store.fielddefs})
            except (TypesysError, ValueError) as err:
                raise BagError(f"{self.path}: definition of {msgtype} cannot be parsed: {err}") from None

    def topics(self) -> list[TopicInfo]:
        """Return the bag's topics sorted by name, counts summed over their connections."""
        merged: dict[str, TopicInfo] = {}
        for topic, msgtype, _, _, digest, qos, count in self._connections():
            if topic in merged:
                count += merged[topic].count
            merged[topic] = TopicInfo(topic, msgtype, count, digest or _hash(msgtype), qos)
        return sorted(merged.values(), key=lambda t: t.name)

    def time_range(self) -> tuple[int, int] | None:
        """(first, last) message timestamp in ns, or None for an empty bag."""
        if self._reader is not None:
            if not self._reader.message_count:
                return None
            return self._reader.start_time, self._reader.end_time - 1
        stamps = [m.timestamp for s in self._scans for m in s.messages]
        return (min(stamps), max(stamps)) if stamps else None

    def messages(self, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
        """``(topic, msgtype, timestamp_ns, rawdata)`` in time order, optionally for ``topics`` only."""
        wanted = None if topics is None else set(topics)
        if self._reader is not None:
            connections = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
            if not connections:
                return
            try:
                for c, timestamp, raw in self._reader.messages(connections=connections):
                    yield c.topic, c.msgtype, timestamp, raw
            except (ReaderError, apsw.Error, OSError) as err:
                raise BagError(f"{', '.join(map(str, _storage_files(self.path)))}: {err}") from None
            return
        for scan in self._scans:  # split bags are salvaged file by file
            cache = {}
            with scan.path.open("rb") as file:
                for m in scan.messages:
                    topic, sid = scan.channels.get(m.channel_id, ("", 0))
                    if topic and (wanted is None or topic in wanted):
                        yield topic, scan.schemas.get(sid, ("",))[0], m.timestamp, scan.read(m, file, cache)

    def close(self) -> None:
        """Close the bag."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _hash(msgtype: str) -> str:
    try:
        return typestore().hash_rihs01(msgtype)
    except (KeyError, TypesysError):
        return ""


def read_bag(path, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, msgtype, timestamp_ns, rawdata)`` of the readable messages of a bag, in time order."""
    with BagReader(path) as bag:
        yield from bag.messages(topics)


def bag_info(path) -> dict:
    """Summary of a bag as plain data (what ``bifocal_bag info`` prints)."""
    with BagReader(path) as bag:
        span = bag.time_range()
        topics = bag.topics()
        return {
            "path": str(bag.path),
            "storage": bag.storage,
            "message_count": sum(t.count for t in topics),
            "start_ns": span[0] if span else None,
            "end_ns": span[1] if span else None,
            "duration_s": (span[1] - span[0]) / 1e9 if span else 0.0,
            "topics": [{"name": t.name, "type": t.msgtype, "count": t.count, "type_hash": t.type_hash}
                       for t in topics],
            "damage": bag.damage,
        }
