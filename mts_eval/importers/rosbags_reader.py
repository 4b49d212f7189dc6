"""ROS 1 bags (any chunk compression), ROS 2 bag folders (sqlite3 or mcap storage, split
bags) and plain ROS 2 MCAP files, through rosbags' AnyReader."""

from __future__ import annotations

import json
from collections.abc import Collection, Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from mts_eval.errors import MtsError
from mts_eval.importers import zerocopy
from mts_eval.importers.base import Message, RecordingInfo, TopicInfo
from mts_eval.importers.fastmsg import FAST_TYPES, fast_parse
from mts_eval.importers.mcap_reader import chunks_without_crc, mcap_files, mcap_trial_metadata
from mts_eval.layout import METADATA_NAME
from mts_eval.layout.typestore import standard_digest, typestore_with

Definitions = tuple[tuple[str, str, str, str], ...]  # (format, msgtype, text, digest)


def _types_of(fmt: str, msgtype: str, text: str) -> dict[str, Any]:
    """The types one connection's definition declares (as rosbags' AnyReader reads it)."""
    if fmt == MessageDefinitionFormat.MSG.name:
        return dict(get_types_from_msg(text, msgtype))
    sep = "=" * 80 + "\n"
    if not text.startswith(f"{sep}IDL: "):
        return dict(get_types_from_idl(text))
    types: dict[str, Any] = {}
    for block in text.split(sep)[1:]:
        types.update(get_types_from_idl(block.split("\n", 1)[1]))
    return types


@lru_cache(maxsize=16)
def typestore_of(definitions: Definitions, is2: bool) -> Any:
    """The typestore of a recording's message definitions, each distinct one parsed once,
    with rosbags' digest check. Cached: the trials of one rig share one typestore."""
    types: dict[str, Any] = {}
    for fmt, msgtype, text, _ in definitions:
        types.update(_types_of(fmt, msgtype, text))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    for _fmt, msgtype, _, digest in definitions:
        have = store.hash_rihs01(msgtype) if is2 else store.generate_msgdef(msgtype)[1]
        if digest and have != digest:
            raise AnyReaderError(f"Message type {msgtype!r} hash mismatch {have} != {digest}")
    return store


class _AnyReader(AnyReader):
    """rosbags' AnyReader, except that its typestore comes from ``typestore_of``: rosbags
    0.11 parses every connection's definition, i.e. the Image definition once per camera.

    ``fast`` holds the types ``fast_parse`` may read: those of FAST_TYPES whose definition
    in the recording is the standard one (a ROS 1 type by the MD5 sum every connection
    declares, a ROS 2 type by the hash of the definition it embeds, or no definition: the
    standard store's). Any other definition is read by rosbags from its own text, and a
    fixed-layout parser never reads fields the recording defines otherwise. A ROS 1 type
    whose MD5 sum is the standard one is not parsed at opening (its text is not needed);
    should one of its messages need rosbags after all, the whole typestore is built then."""

    fast: frozenset[str] = frozenset()
    _deferred: Definitions = ()

    def _open(self) -> None:
        assert self.stack
        for reader in self.readers:
            self.stack.enter_context(reader)
        self.connections = [c for r in self.readers for c in r.connections]
        defined = tuple(
            sorted(
                {
                    (c.msgdef.format.name, c.msgtype, c.msgdef.data, c.digest or "")
                    for c in self.connections
                    if c.msgdef.format != MessageDefinitionFormat.NONE
                }
            )
        )
        standard = set() if self.is2 else _standard_ros1(defined)
        rest = tuple(d for d in defined if d[1] not in standard)
        if rest:
            self.typestore = typestore_of(rest, self.is2)
        elif self.connections and not defined and self.default_typestore is not None:
            self.typestore = self.default_typestore
        elif self.connections and not defined:
            raise AnyReaderError("Bag contains no type definitions.")
        else:  # no connections, or only standard types (parsed when a message needs it)
            self.typestore = get_typestore(Stores.EMPTY)
        if standard:
            self._deferred = defined
        self.fast = frozenset(standard) if not self.is2 else _standard_ros2(self, defined)

    def deserialize(self, rawdata: bytes, typ: str) -> object:
        if self._deferred and any(d[1] == typ for d in self._deferred):
            self.typestore, self._deferred = typestore_of(self._deferred, self.is2), ()
        return super().deserialize(rawdata, typ)


def _standard_ros1(defined: Definitions) -> set[str]:
    """The FAST_TYPES whose every ROS 1 definition declares the standard MD5 sum."""
    fast = {m for _, m, _, _ in defined if m in FAST_TYPES}
    return {
        m for m in fast if all(d == standard_digest(m, True) for _, t, _, d in defined if t == m)
    }


def _standard_ros2(reader: AnyReader, defined: Definitions) -> frozenset[str]:
    """The FAST_TYPES whose ROS 2 definition, as parsed, hashes as the standard one's (or
    that the recording does not define: the default typestore's are standard)."""
    own = {m for _, m, _, _ in defined}
    used = {c.msgtype for c in reader.connections} & FAST_TYPES
    return frozenset(
        m
        for m in used
        if m not in own or reader.typestore.hash_rihs01(m) == standard_digest(m, False)
    )


def _rosbag2_layout(sub: Any) -> tuple[str, str, dict[str, Any]]:
    """A rosbag2 reader's storage plugin, compression and custom data, as rosbags parsed
    them from metadata.yaml on opening (the YAML is read once: it is slow to parse)."""
    folder = sub.storage  # the bag folder's reader, holding its storage files' readers
    first = folder.storages[0] if folder.storages else None
    storage = next((k for k, cls in folder.STORAGE_PLUGINS.items() if isinstance(first, cls)), "?")
    meta = folder.metadata
    comp = str(meta.compression_format or "none")
    if meta.compression_mode:
        comp += f" ({meta.compression_mode})"
    return storage, comp, dict(meta.custom or {})


def _compression_ros1(reader: Any) -> str:
    kinds = {
        c.decompressor.__module__.split(".")[0] for c in getattr(reader, "chunks", {}).values()
    }
    names = {"bz2": "bz2", "lz4": "lz4"}
    found = sorted(names.get(k, "none") for k in kinds) or ["none"]
    return ",".join(sorted(set(found)))


class RosbagsRecording:
    """A recording opened with AnyReader. ``unverified_chunks``: how many MCAP chunks the
    last full ``messages`` pass read without a CRC to check them against."""

    unverified_chunks = 0

    def __init__(self, path: Path, msg_texts: dict[str, str], metadata: dict[str, Any]) -> None:
        self.path = path
        try:
            self.reader = _AnyReader([path], default_typestore=typestore_with(msg_texts))
            self.reader.open()
        except (AnyReaderError, OSError, ValueError, KeyError, IndexError) as err:
            gap = zerocopy.ros1_index_gap(path) if path.is_file() else None
            said = f" ({gap})" if gap else ""
            raise MtsError(f"{path}: cannot be read as a ROS bag: {err}{said}") from None
        self.info = self._info(metadata)

    def _info(self, metadata: dict[str, Any]) -> RecordingInfo:
        r = self.reader
        topics: dict[str, TopicInfo] = {}
        for c in r.connections:
            old = topics.get(c.topic)
            topics[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount + (old.count if old else 0))
        sub = r.readers[0]
        if self.path.is_dir():
            container = "ros2 bag"
            storage, comp, custom = _rosbag2_layout(sub)
            if METADATA_NAME in custom:
                metadata = {
                    **_parse_json(custom[METADATA_NAME], self.path, "custom_data"),
                    **metadata,
                }
            elif storage == "mcap":  # else an MCAP metadata record of the bag's files
                for f in sorted(self.path.glob("*.mcap")):
                    metadata = mcap_trial_metadata(f) or metadata
        elif self.path.suffix == ".mcap":
            container, storage, comp = "mcap", "mcap (ros2 profile)", "per chunk"
        else:
            container, storage, comp = "ros1 bag", "rosbag v2.0", _compression_ros1(sub)
        start, end = (r.start_time, r.end_time) if r.message_count else (0, 0)
        return RecordingInfo(self.path, container, storage, comp, start, end, topics, metadata)

    def messages(self, topics: Collection[str]) -> Iterator[Message]:
        conns = [c for c in self.reader.connections if c.topic in topics]
        if not conns:
            return
        conn, t, is2, fast = None, 0, self.reader.is2, self.reader.fast
        try:
            source = zerocopy.messages(
                self.reader, conns, verify=zerocopy.VERIFY_CRC
            ) or self.reader.messages(conns)
            for conn, t, raw in source:
                msg = fast_parse(conn.msgtype, raw, is2) if conn.msgtype in fast else None
                if msg is None:
                    msg = self.reader.deserialize(bytes(raw), conn.msgtype)
                yield Message(conn.topic, conn.msgtype, t, msg)
            self.unverified_chunks = (
                source.unverified
                if isinstance(source, zerocopy.McapMessages)
                else self._unverified_files()
            )
        except MtsError:
            raise
        except Exception as err:  # noqa: BLE001 - corrupt data of any kind is one clear line
            where = f"{conn.topic} at log time {t / 1e9:.3f} s" if conn else "reading messages"
            raise MtsError(
                f"{self.path}: {where}: cannot be decoded: {type(err).__name__}: {err}"
            ) from None

    def _unverified_files(self) -> int:
        """The MCAP chunks of the recording's files that carry no CRC (rosbags' own reader
        checks those that do); 0 for a ROS 1 bag or sqlite3 storage, which carry none."""
        if "mcap" not in self.info.storage:
            return 0
        return sum(chunks_without_crc(f)[1] for f in mcap_files(self.path))

    def times(self) -> Iterator[tuple[str, int]]:
        """Every message's (topic, log time), chunk checksums verified where there are."""
        conns = self.reader.connections
        try:
            source = zerocopy.messages(self.reader, conns, verify=True) or self.reader.messages()
            for conn, t, _ in source:
                yield conn.topic, t
        except Exception as err:  # noqa: BLE001
            raise MtsError(
                f"{self.path}: truncated or corrupt: {type(err).__name__}: {err}"
            ) from None

    def close(self) -> None:
        self.reader.close()


def _parse_json(text: str, path: Path, where: str) -> dict[str, Any]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise MtsError(f"{path}: {where}: trial metadata is not JSON: {err}") from None
    if not isinstance(doc, dict):
        raise MtsError(f"{path}: {where}: trial metadata must be a JSON object")
    return doc
