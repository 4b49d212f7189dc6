"""Open any supported recording: one small table from path shape to reader."""

from __future__ import annotations

from pathlib import Path

from mts_eval.errors import MtsError
from mts_eval.importers.base import Recording
from mts_eval.importers.mcap_reader import McapRos1Recording, mcap_profile, mcap_trial_metadata
from mts_eval.importers.rosbags_reader import RosbagsRecording


def open_recording(path: str | Path, msg_texts: dict[str, str] | None = None) -> Recording:
    """A ROS 1 bag, a ROS 2 bag folder or an MCAP file, as a Recording.

    ``msg_texts`` are custom message definitions to fall back on when the recording
    embeds none (the rig profile's .msg files)."""
    p = Path(path)
    if not p.exists():
        raise MtsError(f"{p}: no such file or folder")
    if p.is_file() and p.stat().st_size == 0:
        raise MtsError(f"{p}: file is empty (0 bytes)")
    texts = msg_texts or {}
    if p.suffix in (".db3", ".mcap") and (p.parent / "metadata.yaml").exists():
        p = p.parent  # a file of a ROS 2 bag folder: the folder, so its metadata is read
    if p.is_dir():
        meta = {}
        for f in sorted(p.glob("*.mcap")):
            meta = mcap_trial_metadata(f) or meta
        return RosbagsRecording(p, texts, meta)
    if p.suffix == ".mcap":
        profile, meta = mcap_profile(p), mcap_trial_metadata(p)
        if profile == "ros1":
            return McapRos1Recording(p, meta)
        return RosbagsRecording(p, texts, meta)
    return RosbagsRecording(p, texts, {})
