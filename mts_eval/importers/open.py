"""Open any supported recording: one small table from path shape to reader."""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import Any, TypeVar

from mts_eval.errors import MtsError, first_few
from mts_eval.importers.base import Message, Recording, RecordingInfo
from mts_eval.importers.mcap_reader import McapRos1Recording, mcap_profile, mcap_trial_metadata
from mts_eval.importers.rosbags_reader import RosbagsRecording

T = TypeVar("T")


def _unreadable(path: Path, err: Exception) -> MtsError:
    return MtsError(f"{path}: cannot be read (corrupt?): {type(err).__name__}: {err}")


def _guard(path: Path, fn: Callable[[], T]) -> T:
    """``fn()``; any error of the parsers below (zstd, lz4, the type system, struct, an
    allocation a corrupt length asks for) becomes one MtsError naming the file."""
    try:
        return fn()
    except MtsError:
        raise
    except Exception as err:  # noqa: BLE001 - corrupt bytes fail in any library's way
        raise _unreadable(path, err) from None


class _Guarded:
    """A Recording whose every call fails as one MtsError naming the file."""

    def __init__(self, rec: Recording, path: Path) -> None:
        self.recording, self._path = rec, path  # the reader inside
        self.info: RecordingInfo = rec.info

    def _iterate(self, it: Iterator[Any]) -> Iterator[Any]:
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except MtsError:
                raise
            except Exception as err:  # noqa: BLE001 - see _guard
                raise _unreadable(self._path, err) from None
            yield item

    def messages(self, topics: Collection[str]) -> Iterator[Message]:
        return self._iterate(_guard(self._path, lambda: iter(self.recording.messages(topics))))

    def times(self) -> Iterator[tuple[str, int]]:
        return self._iterate(_guard(self._path, lambda: iter(self.recording.times())))

    @property
    def unverified_chunks(self) -> int:
        return self.recording.unverified_chunks

    def close(self) -> None:
        _guard(self._path, self.recording.close)


def open_recording(path: str | Path, msg_texts: dict[str, str] | None = None) -> Recording:
    """A ROS 1 bag, a ROS 2 bag folder or an MCAP file, as a Recording whose failures on
    corrupt bytes are each one MtsError naming the file.

    ``msg_texts`` are custom message definitions to fall back on when the recording
    embeds none (the rig profile's .msg files)."""
    p = Path(path)
    return _Guarded(_guard(p, lambda: _open(p, msg_texts)), p)


def _open(p: Path, msg_texts: dict[str, str] | None) -> Recording:
    if not p.exists():
        raise MtsError(f"{p}: no such file or folder")
    if p.is_file() and p.stat().st_size == 0:
        raise MtsError(f"{p}: file is empty (0 bytes)")
    texts = msg_texts or {}
    if p.suffix in (".db3", ".mcap") and (p.parent / "metadata.yaml").exists():
        p = p.parent  # a file of a ROS 2 bag folder: the folder, so its metadata is read
    elif p.suffix == ".db3":
        raise MtsError(
            f"{p}: a ROS 2 sqlite3 file without the metadata.yaml of its bag folder, which "
            f"rosbags needs to read it: rebuild it with `ros2 bag reindex {p.parent}`"
        )
    if p.is_dir() and not (p / "metadata.yaml").exists():
        files = sorted(f.name for f in p.iterdir() if f.suffix in (".mcap", ".db3"))
        bags = sorted(f.name for f in p.iterdir() if f.suffix == ".bag")
        if bags and not files:
            raise MtsError(
                f"{p}: a folder of {len(bags)} ROS 1 bag(s) ({first_few(bags)}), not one "
                f"recording: give the bags themselves ({p / '*.bag'}) or a manifest.toml"
            )
        if not files:
            raise MtsError(
                f"{p}: a folder that is not a recording (no metadata.yaml, no .bag, .mcap "
                f"or .db3 files)"
            )
        raise MtsError(
            f"{p}: a ROS 2 bag folder without metadata.yaml (it holds {', '.join(files)}): "
            f"rebuild it with `ros2 bag reindex {p}`"
            + (", or give the .mcap file itself" if files[0].endswith(".mcap") else "")
        )
    if p.is_dir():  # its trial metadata: custom_data, else its MCAP files' records
        return RosbagsRecording(p, texts, {})
    if p.suffix == ".mcap":
        profile, meta = mcap_profile(p), mcap_trial_metadata(p)
        if profile == "ros1":
            return McapRos1Recording(p, meta)
        return RosbagsRecording(p, texts, meta)
    return RosbagsRecording(p, texts, {})
