"""Zero-copy message reading for ROS 1 bags and MCAP-stored ROS 2 bags.

rosbags parses the recording's index (connections, chunk positions, per-message offsets);
here the message bytes are then taken as memoryviews of the memory-mapped file (or of a
chunk decompressed once) instead of being copied record by record. Images decoded from
them stay views of the file's pages, so a trial costs no more memory than the captures
being used. Anything this path does not cover (split or sqlite3 bags, per-message
compression, unindexed MCAP) returns None and the caller uses rosbags' own reader.
"""

from __future__ import annotations

import heapq
import mmap
import struct
from collections.abc import Collection, Generator, Iterator
from itertools import chain
from operator import itemgetter
from pathlib import Path
from typing import Any

from isal.isal_zlib import crc32  # zlib's CRC-32, about 6 times as fast (ISA-L)
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag2.storage_mcap import DECOMPRESSORS, McapReader

from mts_eval.importers import crc

Raw = tuple[Any, int, memoryview]  # (connection, log time ns, message bytes)

# Every read verifies MCAP chunk CRCs; only the benchmark's reference run turns this off.
VERIFY_CRC = True

_U32 = struct.Struct("<I")
_MCAP_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_MCAP_RECORD = struct.Struct("<BQ")  # opcode, length
_ROS1_MSGDATA, _ROS1_CONNECTION = b"\x02", b"\x07"  # record header op values


def _map(path: Path) -> memoryview:
    """The whole file, read-only and memory-mapped (the mapping lives while views do)."""
    with path.open("rb") as fh:
        return memoryview(mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ))


def _slice(buf: memoryview, start: int, size: int, what: str) -> memoryview:
    if start < 0 or size < 0 or start + size > len(buf):
        raise ValueError(f"{what} at byte {start} (+{size}) lies beyond the data ({len(buf)})")
    return buf[start : start + size]


def messages(
    reader: Any, connections: Collection[Any], verify: bool = False
) -> Iterator[Raw] | McapMessages | None:
    """Messages of ``connections`` in log-time order, from an open rosbags AnyReader, or
    None when the recording is not one this path reads. ``verify``: check each MCAP
    chunk's CRC (a pass over its bytes; ROS 1 bags carry none)."""
    if len(getattr(reader, "readers", ())) != 1:
        return None
    sub = reader.readers[0]
    if isinstance(sub, Ros1Reader):
        return _ros1(sub, connections) if hasattr(sub, "indexes") else None
    storage = getattr(sub, "storage", None)
    inner = storage if isinstance(storage, McapReader) else _single_mcap(storage)
    if inner is None:
        return None
    by_name = {(c.topic, c.msgtype): c for c in connections}
    chans = {c.id: by_name.get((c.topic, c.msgtype)) for c in inner.connections}
    return _mcap(inner, {i: c for i, c in chans.items() if c is not None}, verify)


def _single_mcap(storage: Any) -> McapReader | None:
    """The one MCAP file of a bag folder without per-message compression, else None."""
    storages = getattr(storage, "storages", None) or []
    if len(storages) != 1 or not isinstance(storages[0], McapReader):
        return None
    return None if storage.metadata.compression_mode == "message" else storages[0]


def _ros1_fields(header: memoryview) -> dict[bytes, bytes]:
    """The fields of a ROS 1 record header (``len name=value`` repeated)."""
    raw, pos, fields = bytes(header), 0, {}
    while pos + 4 <= len(raw):
        n = int.from_bytes(raw[pos : pos + 4], "little")
        name, _, value = raw[pos + 4 : pos + 4 + n].partition(b"=")
        fields[name] = value
        pos += 4 + n
    return fields


ROS1_MAGIC = b"#ROSBAG V2.0\n"


def ros1_index_gap(path: Path) -> str | None:
    """Why a ROS 1 bag's index cannot be read, where its bag header says so: none written
    (rosbag record stopped before it closed the file) or one past the file's end (a copy
    cut short); None where the header does not say (or the file is no ROS 1 bag)."""
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
            size = fh.seek(0, 2)
    except OSError:
        return None
    if not head.startswith(ROS1_MAGIC) or len(head) < len(ROS1_MAGIC) + 4:
        return None
    (hlen,) = _U32.unpack_from(head, len(ROS1_MAGIC))
    fields = _ros1_fields(memoryview(head)[len(ROS1_MAGIC) + 4 : len(ROS1_MAGIC) + 4 + hlen])
    index_pos = int.from_bytes(fields.get(b"index_pos", b""), "little")
    if b"index_pos" in fields and index_pos == 0:
        return (
            "it has no index: its rosbag record was stopped before it closed the file "
            "(`rosbag reindex` rebuilds the index from what was written)"
        )
    if index_pos >= size:
        return (
            f"it ends at byte {size}, without the index that begins at byte {index_pos}: the "
            "file is cut short (copy it again; `rosbag reindex` recovers what is left)"
        )
    return None


# A message record's header as rosbags and rospy write it (op, conn, time) and as the C++
# rosbag does (its fields sorted by name: conn, op, time); any other is parsed field by field.
_OP, _CONN = b"\x04\x00\x00\x00op=", b"\t\x00\x00\x00conn="


def _op_conn(chunk: memoryview, start: int, size: int) -> tuple[bytes | None, bytes | None]:
    """The op and conn fields of the record header at ``start`` (``size`` bytes)."""
    if size == 38:  # op (8 bytes), conn (13) and time (17)
        head = bytes(chunk[start : start + 21])
        if head[:7] == _OP and head[8:17] == _CONN:
            return head[7:8], head[17:21]
        if head[:9] == _CONN and head[13:20] == _OP:
            return head[20:21], head[9:13]
    fields = _ros1_fields(_slice(chunk, start, size, "record header"))
    return fields.get(b"op"), fields.get(b"conn")


def _ros1(sub: Ros1Reader, connections: Collection[Any]) -> Iterator[Raw]:
    """ROS 1: rosbags' per-connection index gives chunk and offset of every message."""
    buf = _map(Path(str(sub.path)))
    conns = {c.id: c for c in connections}
    chunk_pos, chunk = -1, memoryview(b"")
    # by log time, ties in the order of ``connections`` (as rosbags' heapq.merge of the
    # per-connection indexes gives them, but sorted in C rather than compared in Python)
    entries = sorted(chain.from_iterable(sub.indexes[i] for i in conns), key=itemgetter(0))
    for entry in entries:
        if entry.chunk_pos != chunk_pos:
            info = sub.chunks[entry.chunk_pos]
            data = _slice(buf, info.datapos, info.datasize, "chunk")
            # the decompressors read any buffer: the mapped slice is not copied to bytes
            unpacked = info.decompressor(data)  # type: ignore[arg-type]
            chunk_pos, chunk = entry.chunk_pos, memoryview(unpacked)
        pos = entry.offset
        while True:
            (hlen,) = _U32.unpack_from(chunk, pos)
            op, conn = _op_conn(chunk, pos + 4, hlen)
            (dlen,) = _U32.unpack_from(chunk, pos + 4 + hlen)
            if op != _ROS1_CONNECTION:
                break
            pos += 8 + hlen + dlen
        if op != _ROS1_MSGDATA or conn is None or len(conn) != 4:
            raise ValueError(f"no message record at chunk {chunk_pos} offset {entry.offset}")
        connection = conns.get(int.from_bytes(conn, "little"))
        if connection is None:
            raise ValueError(f"message record at chunk {chunk_pos} has an unknown connection")
        yield connection, entry.time, _slice(chunk, pos + 8 + hlen, dlen, "message data")


def _chunk_head(buf: memoryview, info: Any) -> tuple[int, int]:
    """Where an MCAP chunk's (compressed) records start in the file, and its stored CRC."""
    head = info.chunk_start_offset + 9  # opcode and record length
    n_comp = _U32.unpack_from(buf, head + 28)[0]
    return head + 40 + n_comp, _U32.unpack_from(buf, head + 24)[0]


def _unpacked(buf: memoryview, info: Any, verify: bool) -> memoryview:
    """One MCAP chunk's records, decompressed (the mapped slice itself when stored
    uncompressed) and, with ``verify``, checked against the chunk's CRC."""
    start, stored_crc = _chunk_head(buf, info)
    data = _slice(buf, start, info.compressed_size, "chunk data")
    unpack = DECOMPRESSORS[info.compression]  # reads any buffer: the slice is not copied
    records = memoryview(unpack(data, info.uncompressed_size))  # type: ignore[arg-type]
    if len(records) != info.uncompressed_size:
        raise ValueError(f"chunk at byte {info.chunk_start_offset} has the wrong size")
    if verify and stored_crc and crc32(records) != stored_crc:
        raise ValueError(f"chunk at byte {info.chunk_start_offset}: checksum mismatch")
    return records


def _stored(buf: memoryview, info: Any) -> tuple[int, int, int]:
    """An uncompressed chunk's records (start, size) in the file and its stored CRC; a
    chunk that does not fit the file gives (0, 0, 0), for ``_unpacked`` to refuse."""
    if info.chunk_start_offset + 49 > len(buf):  # its header lies past the end
        return 0, 0, 0
    start, stored_crc = _chunk_head(buf, info)
    size = info.compressed_size
    if size != info.uncompressed_size or start + size > len(buf):
        return 0, 0, 0
    return start, size, stored_crc


class _Chunks:
    """Chunks' records, each checked against its CRC before it is handed out (with
    ``verify``): where they are stored uncompressed, by a worker thread ahead of the
    reader (``crc.checker``, in the order a log-time merge opens them: by start time),
    else as each is opened."""

    def __init__(self, buf: memoryview, chunks: list[Any], verify: bool) -> None:
        self.buf, self.verify = buf, verify
        self.unverified = 0  # chunks opened that carry no CRC (the writer computed none)
        order = sorted(chunks, key=lambda c: c.message_start_time)  # stable, as merge is
        self.slot = {c.chunk_start_offset: j for j, c in enumerate(order)}
        stored = verify and all(c.compression == "" for c in order)
        self.ahead = crc.checker(buf, [_stored(buf, c) for c in order]) if stored else None

    def records(self, info: Any) -> memoryview:
        self.unverified += self.verify and _chunk_head(self.buf, info)[1] == 0
        if self.ahead is None:
            return _unpacked(self.buf, info, self.verify)
        verdict = self.ahead.good(self.slot[info.chunk_start_offset])
        if verdict is None:  # the worker could not check it
            return _unpacked(self.buf, info, True)
        records = _unpacked(self.buf, info, False)
        if not verdict:
            raise ValueError(f"chunk at byte {info.chunk_start_offset}: checksum mismatch")
        return records

    def close(self) -> None:
        if self.ahead is not None:
            self.ahead.close()


def _mcap_chunk(info: Any, chans: dict[int, Any], chunks: _Chunks) -> Iterator[Raw | None]:
    """One MCAP chunk's messages in log-time order, after a None that stands for its start
    time (so a heap merge opens the chunk only when its turn comes)."""
    yield None
    records = chunks.records(info)
    found, pos = [], 0
    while pos < len(records):
        op, n = _MCAP_RECORD.unpack_from(records, pos)
        if op == 0x05:
            channel, _, log_time, _ = _MCAP_MESSAGE.unpack_from(records, pos + 9)
            if channel in chans:
                start = pos + 9 + _MCAP_MESSAGE.size
                found.append((log_time, channel, start, pos + 9 + n))
        pos += 9 + n
    if pos != len(records):
        raise ValueError(f"chunk at byte {info.chunk_start_offset} ends inside a record")
    found.sort(key=lambda m: m[0])
    for log_time, channel, start, end in found:
        yield chans[channel], log_time, records[start:end]


def _mcap(storage: McapReader, chans: dict[int, Any], verify: bool) -> McapMessages | None:
    """MCAP storage: every chunk holding one of the channels, merged by log time."""
    if not storage.chunks or any(c.compression not in DECOMPRESSORS for c in storage.chunks):
        return None
    used = [c for c in storage.chunks if any(c.channel_count.get(i, 0) for i in chans)]
    chunks = _Chunks(_map(Path(str(storage.path))), used, verify)
    sources = [_keyed(c.message_start_time, _mcap_chunk(c, chans, chunks)) for c in used]
    return McapMessages(heapq.merge(*sources, key=lambda m: m[0]), chunks)


class McapMessages(Iterator[Raw]):
    """An MCAP file's messages in log-time order; ``unverified``: how many of the chunks
    read so far carry no CRC to check them against (with ``verify``)."""

    def __init__(self, merge: Iterator[tuple[int, Raw | None]], chunks: _Chunks) -> None:
        self._chunks = chunks
        self._it = _merged(merge, chunks)

    def __iter__(self) -> Generator[Raw, None, None]:
        return self._it  # a loop resumes the generator itself, not a method per message

    def __next__(self) -> Raw:
        return next(self._it)

    @property
    def unverified(self) -> int:
        return self._chunks.unverified


def _merged(merge: Iterator[tuple[int, Raw | None]], chunks: _Chunks) -> Generator[Raw, None, None]:
    try:
        yield from (m[1] for m in merge if m[1] is not None)
    finally:
        chunks.close()


def _keyed(start_ns: int, chunk: Iterator[Raw | None]) -> Iterator[tuple[int, Raw | None]]:
    for m in chunk:
        yield (start_ns, None) if m is None else (m[1], m)
