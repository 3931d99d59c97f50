"""Salvage the intact messages of a damaged MCAP file by scanning its records in order.

rosbags needs the footer and summary at the end of an MCAP file, so a file cut off by a
killed recorder or an interrupted copy is unreadable to it. The data section is a plain
sequence of records, though: schemas, channels and messages (also inside chunks) can be
read one by one up to the first damaged record.
"""
from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.storage_mcap import decompress

MAGIC = b"\x89MCAP0\r\n"
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _FOOTER, _DATA_END = 0x03, 0x04, 0x05, 0x06, 0x02, 0x0F
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEADER = struct.Struct("<QQQI")   # start time, end time, uncompressed size, crc


class _Truncated(Exception):
    pass


@dataclass
class ScannedMessage:
    """Where one message of an MCAP file is: log time, channel, chunk, offset and size."""

    timestamp: int
    channel_id: int
    chunk: int | None    # index into McapScan.chunks, None for a record outside chunks
    offset: int          # in the file, or in the decompressed chunk
    size: int


@dataclass
class McapScan:
    """What a scan found: schemas {id: (name, encoding, text)}, channels {id: (topic, schema id)}."""

    path: Path
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    messages: list = field(default_factory=list)
    chunks: list = field(default_factory=list)   # (file offset, compressed size, compression, size)
    damage: str | None = None

    def read(self, message: ScannedMessage, file, cache: dict) -> bytes:
        """Return the serialised bytes of ``message`` from ``file``; ``cache`` keeps the last decompressed chunk."""
        if message.chunk is None:
            file.seek(message.offset)
            return file.read(message.size)
        offset, compressed_size, compression, size = self.chunks[message.chunk]
        if compression == "":
            file.seek(offset + message.offset)
            return file.read(message.size)
        if cache.get("index") != message.chunk:  # messages come in time order: one chunk at a time
            file.seek(offset)
            cache.update(index=message.chunk, data=decompress(file.read(compressed_size), compression, size, 0))
        return cache["data"][message.offset:message.offset + message.size]


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    (length,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + length
    if end > len(buf):
        raise _Truncated
    return bytes(buf[pos + 4:end]).decode(), end


def _records(buf: memoryview, base: int, chunk: int | None, scan: McapScan) -> int:
    """Parse the records in ``buf``; returns how many bytes were intact."""
    pos = 0
    while pos < len(buf):
        if pos + 9 > len(buf):
            return pos
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        body = pos + 9
        end = body + length
        if op in (_FOOTER, _DATA_END):
            return len(buf)
        if end > len(buf):
            if op == _CHUNK and chunk is None:
                _partial_chunk(buf[body:], base + body, scan)
            return pos
        try:
            if op == _SCHEMA:
                (sid,) = struct.unpack_from("<H", buf, body)
                name, p = _string(buf, body + 2)
                encoding, p = _string(buf, p)
                (size,) = struct.unpack_from("<I", buf, p)
                scan.schemas[sid] = (name, encoding, bytes(buf[p + 4:p + 4 + size]).decode())
            elif op == _CHANNEL:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic, _ = _string(buf, body + 4)
                scan.channels[cid] = (topic, sid)
            elif op == _MESSAGE:
                cid, _, log_time, _ = _MESSAGE_HEADER.unpack_from(buf, body)
                data = body + _MESSAGE_HEADER.size
                scan.messages.append(ScannedMessage(log_time, cid, chunk, base + data, end - data))
            elif op == _CHUNK and chunk is None:
                _chunk(buf[body:end], base + body, scan)
        except (struct.error, _Truncated, UnicodeDecodeError, ReaderError):
            return pos
        pos = end
    return pos


def _chunk_layout(buf: memoryview) -> tuple[int, str, int, int]:
    """(uncompressed size, compression, records offset, records size) of a chunk body."""
    _, _, size, _ = _CHUNK_HEADER.unpack_from(buf, 0)
    compression, p = _string(buf, _CHUNK_HEADER.size)
    (records_size,) = struct.unpack_from("<Q", buf, p)
    return size, compression, p + 8, records_size


def _chunk(buf: memoryview, base: int, scan: McapScan) -> None:
    size, compression, start, records_size = _chunk_layout(buf)
    scan.chunks.append((base + start, records_size, compression, size))
    index = len(scan.chunks) - 1
    if compression == "":
        _records(buf[start:start + records_size], 0, index, scan)
    else:
        data = decompress(bytes(buf[start:start + records_size]), compression, size, 0)
        _records(memoryview(data), 0, index, scan)


def _partial_chunk(buf: memoryview, base: int, scan: McapScan) -> None:
    """Index the whole records an uncompressed chunk cut off by the damage still holds before it."""
    try:
        size, compression, start, _ = _chunk_layout(buf)
    except (struct.error, _Truncated):
        return
    if compression == "":
        scan.chunks.append((base + start, 0, "", size))
        _records(buf[start:], 0, len(scan.chunks) - 1, scan)


def scan_mcap(path: Path) -> McapScan:
    """Index every intact record of ``path``; ``damage`` describes where the scan stopped."""
    scan = McapScan(path)
    with path.open("rb") as file:
        size = path.stat().st_size
        if size < len(MAGIC) or file.read(len(MAGIC)) != MAGIC:
            scan.damage = f"{path} is no MCAP file (bad magic)"
            return scan
        # A mapping instead of read_bytes(): bags are often larger than the free memory.
        with mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
            buf = memoryview(data)
            try:
                intact = len(MAGIC) + _records(buf[len(MAGIC):], len(MAGIC), None, scan)
                complete = data[-len(MAGIC):] == MAGIC
            finally:
                buf.release()
    if intact < size or not complete:
        scan.damage = (f"{path} is damaged at byte {intact} of {size}: "
                       f"{len(scan.messages)} messages before it are readable")
    scan.messages.sort(key=lambda m: m.timestamp)
    return scan
