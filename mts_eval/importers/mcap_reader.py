"""MCAP files through the mcap package: trial metadata records of any MCAP file, and the
messages of ROS 1-profile MCAP files (which rosbags does not read)."""

from __future__ import annotations

import json
import struct
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from mts_eval.errors import MtsError
from mts_eval.importers.base import Message, RecordingInfo, TopicInfo
from mts_eval.importers.fastmsg import FAST_TYPES, fast_parse
from mts_eval.layout import METADATA_NAME
from mts_eval.layout.typestore import standard_digest


def mcap_profile(path: Path) -> str:
    """The MCAP header's profile ('ros1', 'ros2', ...); MtsError if not an MCAP file."""
    try:
        with path.open("rb") as fh:
            return make_reader(fh).get_header().profile
    except (McapError, OSError, ValueError, EOFError, struct.error) as err:
        raise MtsError(f"{path}: not a readable MCAP file: {err}") from None


def mcap_trial_metadata(path: Path) -> dict[str, Any]:
    """The ``mts_trial`` metadata record (``{"json": "..."}``) of an MCAP file, if any."""
    try:
        with path.open("rb") as fh:
            for record in make_reader(fh).iter_metadata():
                if record.name == METADATA_NAME and "json" in record.metadata:
                    doc = json.loads(record.metadata["json"])
                    if isinstance(doc, dict):
                        return doc
    except json.JSONDecodeError as err:
        raise MtsError(f"{path}: metadata {METADATA_NAME!r} is not JSON: {err}") from None
    except (McapError, OSError, ValueError, EOFError, struct.error, KeyError):
        return {}  # no summary / metadata index: nothing embedded that we can find cheaply
    return {}


CHUNK_CRC_AT = 9 + 24  # opcode, record length, then start / end time and size: the CRC


def chunks_without_crc(path: Path) -> tuple[int, int]:
    """How many chunks an MCAP file has, and how many of them carry no CRC (0: the writer
    computed none), from its summary; (0, 0) when it has no chunk index."""
    try:
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
            if summary is None:
                return 0, 0
            missing = 0
            for index in summary.chunk_indexes:
                fh.seek(index.chunk_start_offset + CHUNK_CRC_AT)
                missing += struct.unpack("<I", fh.read(4))[0] == 0
            return len(summary.chunk_indexes), missing
    except (McapError, OSError, ValueError, EOFError, struct.error) as err:
        raise MtsError(f"{path}: not a readable MCAP file: {err}") from None


def mcap_files(path: Path) -> list[Path]:
    """The MCAP files of a recording: the file itself, or those of a bag folder (or of the
    folder of a file inside it)."""
    if path.suffix == ".mcap":
        return [path]
    return sorted((path if path.is_dir() else path.parent).glob("*.mcap"))


def _ros2_name(name: str) -> str:
    pkg, _, typ = name.rpartition("/")
    return name if "/msg/" in name else f"{pkg}/msg/{typ}"


class McapRos1Recording:
    """A ROS 1-profile MCAP file; types come from the schemas it embeds (ros1msg).
    ``unverified_chunks`` as RosbagsRecording's."""

    unverified_chunks = 0

    def __init__(self, path: Path, metadata: dict[str, Any]) -> None:
        self.path = path
        self.store = get_typestore(Stores.EMPTY)
        try:
            with path.open("rb") as fh:
                reader = make_reader(fh)
                summary = reader.get_summary()
                if summary is None:
                    raise MtsError(f"{path}: MCAP file has no summary (truncated?)")
                stats = summary.statistics
                types: dict[str, Any] = {}
                for schema in summary.schemas.values():
                    types.update(get_types_from_msg(schema.data.decode(), _ros2_name(schema.name)))
                self.store.register(types)
                self.channels = {
                    cid: (ch.topic, _ros2_name(summary.schemas[ch.schema_id].name))
                    for cid, ch in summary.channels.items()
                }
                # fast_parse reads a type only where its schema is the standard definition
                self.fast = {
                    m
                    for _, m in self.channels.values()
                    if m in FAST_TYPES
                    and self.store.generate_msgdef(m)[1] == standard_digest(m, True)
                }
        except (McapError, OSError, ValueError, EOFError, struct.error) as err:
            raise MtsError(f"{path}: not a readable MCAP file: {err}") from None
        counts = stats.channel_message_counts if stats else {}
        topics: dict[str, TopicInfo] = {}
        for cid, (topic, msgtype) in self.channels.items():
            old = topics.get(topic)
            topics[topic] = TopicInfo(
                topic, msgtype, counts.get(cid, 0) + (old.count if old else 0)
            )
        start, end = (stats.message_start_time, stats.message_end_time) if stats else (0, 0)
        self.info = RecordingInfo(
            path, "mcap", "mcap (ros1 profile)", "per chunk", start, end, topics, metadata
        )

    def _iter(self, topics: Collection[str] | None) -> Iterator[tuple[Any, Any, Any]]:
        with self.path.open("rb") as fh:
            try:
                yield from make_reader(fh, validate_crcs=True).iter_messages(
                    topics=list(topics) if topics else None, log_time_order=True
                )
            except (McapError, OSError, ValueError, EOFError, struct.error) as err:
                raise MtsError(f"{self.path}: truncated or corrupt MCAP: {err}") from None

    def messages(self, topics: Collection[str]) -> Iterator[Message]:
        if not topics:
            return
        yield from self._messages(topics)
        self.unverified_chunks = chunks_without_crc(self.path)[1]  # the others are checked

    def _messages(self, topics: Collection[str]) -> Iterator[Message]:
        for _, channel, message in self._iter(topics):
            _, msgtype = self.channels[channel.id]
            try:
                msg = fast_parse(msgtype, message.data, cdr=False) if msgtype in self.fast else None
                if msg is None:
                    msg = self.store.deserialize_ros1(message.data, msgtype)
            except Exception as err:  # noqa: BLE001 - malformed bytes are one clear line
                raise MtsError(
                    f"{self.path}: {channel.topic} at log time "
                    f"{message.log_time / 1e9:.3f} s: cannot be decoded: {err}"
                ) from None
            yield Message(channel.topic, msgtype, message.log_time, msg)

    def times(self) -> Iterator[tuple[str, int]]:
        for _, channel, message in self._iter(None):
            yield channel.topic, message.log_time

    def close(self) -> None:
        pass
