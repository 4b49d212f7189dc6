"""What every container reader provides: topics, metadata and a time-ordered message stream.

Nothing past the importers sees these types: they end in ``build.py`` as model Steps.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

from mts_eval.model import Step, Trial


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording: message type (``pkg/msg/Type``) and message count."""

    name: str
    msgtype: str
    count: int


class Message(NamedTuple):
    """One deserialised message with its log (receive) time in ns (a tuple: one is made
    for every message of a trial)."""

    topic: str
    msgtype: str
    log_ns: int
    msg: Any


@dataclass
class RecordingInfo:
    """Container facts for ``info``: kind, storage, compression, time span, topics."""

    path: Path
    container: str
    storage: str
    compression: str
    start_ns: int
    end_ns: int
    topics: dict[str, TopicInfo]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def published(self) -> dict[str, TopicInfo]:
        """The topics that hold messages (all of them where the container keeps no
        counts): a topic recorded without any (ros2 bag lists every topic it subscribed
        to) has nothing to read, and is not chosen over one that has."""
        if not self.message_count:
            return self.topics
        return {name: t for name, t in self.topics.items() if t.count}

    @property
    def duration_s(self) -> float:
        return max(self.end_ns - self.start_ns, 0) / 1e9 if self.message_count else 0.0


class Recording(Protocol):
    """A readable recording. ``messages`` yields in log-time order and must not hold the
    recording in memory; ``times`` yields (topic, log_ns) without deserialising.
    ``unverified_chunks``: after a whole ``messages`` pass, how many of the chunks it read
    carry no checksum although their format has one (MCAP chunks whose writer computed
    no CRC; where a reader cannot tell which chunks it read, those of all the files);
    those that carry one are verified."""

    info: RecordingInfo

    @property
    def unverified_chunks(self) -> int: ...

    def messages(self, topics: Collection[str]) -> Iterator[Message]: ...

    def times(self) -> Iterator[tuple[str, int]]: ...

    def close(self) -> None: ...


class TrialSource:
    """What every importer of one trial provides: its header now, its Steps streamed."""

    path: Path
    trial_id: str
    method: str
    condition: dict[str, Any]
    meta: dict[str, Any]
    rig_name: str

    def steps(self) -> Iterator[Step]:
        raise NotImplementedError

    def load(self) -> Trial:
        """All steps in memory as a Trial (for small trials and tests)."""
        return Trial(
            self.trial_id,
            self.method,  # type: ignore[arg-type]  # one of METHODS, checked on reading
            tuple(self.steps()),
            self.condition,
            str(self.path),
            self.rig_name,
        )

    def close(self) -> None:
        """Release the recording (a no-op where nothing stays open)."""
