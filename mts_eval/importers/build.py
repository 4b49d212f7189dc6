"""Recording + rig profile -> streamed model Steps (and a Trial when asked).

Only a few captures are held at a time: images are decoded as they arrive, grouped by the
synchroniser, and a capture becomes a Step once the pose and joint streams have passed its
time (so both can be interpolated) and the next capture has formed (so the controller's
logged values for it have arrived).

The naive baseline's depth image (the rig's ``depth_topic``) is not read: it comes from
a camera of its own (the RGB-D camera, with its own rate, size and clock), and nothing
that replays or reports a trial uses it. Read as one more stream of each capture, a
depth frame it missed dropped the nine images of that capture, and a depth image of
another size than the reference camera's refused every step.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.geometry import get_geometry
from mts_eval.importers.base import Message, Recording, TrialSource
from mts_eval.importers.decode import compressed_rgb, label_image, raw_rgb, rotate
from mts_eval.importers.history import JointStates
from mts_eval.importers.open import open_recording
from mts_eval.importers.sync import ApproximateSync, Capture, SyncStats
from mts_eval.importers.tf import TfBuffer
from mts_eval.layout.rig import DEFAULT_BGR, RigProfile, msg_texts
from mts_eval.model import METHODS, CameraImage, GroundTruth, LoggedValues, Step, TrueGradient

NEVER = 2**63 - 1
T = TypeVar("T")


# cameras whose stamps are further than this from the pose's or the joints' (in median
# receive delay) keep another clock: the poses looked up at their stamps are of another time
CLOCK_TOLERANCE_S = 0.5
# a sync tolerance above this share of the frame period can group images of two captures
MIXABLE_SHARE = 0.5
# what a trial's notes and a replay's warning say of MCAP chunks read without a CRC
UNVERIFIED = (
    "MCAP chunk(s) read carry no CRC (the writer computed none): corrupted bytes in them "
    "cannot be detected"
)


def stamp_ns(msg: Any, fallback: int) -> int:
    """The header stamp in ns, or ``fallback`` (log time) when the message has none or 0."""
    header = getattr(msg, "header", None)
    if header is None:
        return fallback
    t = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return t or fallback


class Clocks:
    """Per source (cameras, tf, joint states, ...): each message's receive delay, its log
    time less its header stamp, and the messages whose header holds no stamp (placed at
    their log time). Sources on one clock show about the same delay."""

    def __init__(self) -> None:
        self.delays: dict[str, list[int]] = {}
        self.unstamped: dict[str, int] = {}

    def stamp(self, source: str, msg: Any, log_ns: int) -> int:
        """``stamp_ns(msg, log_ns)``, noted for ``source``."""
        t = stamp_ns(msg, 0)
        if t:
            self.delays.setdefault(source, []).append(log_ns - t)
        elif getattr(msg, "header", None) is not None:
            self.unstamped[source] = self.unstamped.get(source, 0) + 1
        return t or log_ns

    def tf(self, msg: Any, log_ns: int) -> None:
        """A dynamic tf message's delay, from its first transform's stamp."""
        if msg.transforms:
            stamp = msg.transforms[0].header.stamp
            if t := int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec):
                self.delays.setdefault("tf", []).append(log_ns - t)

    def median_delays_s(self) -> dict[str, float]:
        return {k: float(np.median(v)) / 1e9 for k, v in sorted(self.delays.items())}


class _Where:
    """ "<file>: <topic> at t=<s> s" for an error line, formatted only if one is raised."""

    __slots__ = ("log_ns", "path", "topic")

    def __init__(self, path: Path, topic: str, log_ns: int) -> None:
        self.path, self.topic, self.log_ns = path, topic, log_ns

    def __format__(self, spec: str) -> str:
        return f"{self.path}: {self.topic} at t={self.log_ns / 1e9:.3f} s"


@dataclass
class ImportReport:
    """What the import did, for ``doctor`` and for every output that cites a trial."""

    camera_topics: list[str] = field(default_factory=list)
    # the cameras read from each camera_topics pattern: more than one is a mix, said
    camera_sources: dict[str, list[int]] = field(default_factory=dict)
    sync: SyncStats | None = None
    pose_method: set[str] = field(default_factory=set)
    pose_gap_ns: int = 0
    joint_method: set[str] = field(default_factory=set)
    joint_gap_ns: int = 0
    joint_sets: int = 0  # sets of joint names on the joint-state topic (one per publisher)
    joint_states_without_positions: int = 0  # skipped: names with no positions
    # steps without the controller's logged values in a recording where others have them
    # (with steps = "captures": captures while the arm moved, say)
    unlogged_steps: int = 0
    steps: int = 0
    dropped_captures: list[str] = field(default_factory=list)  # incomplete captures, said
    # messages of a synchronised stream stamped before the one before them (a clock that
    # stepped back): not used, as the synchroniser pairs streams in time order; said
    backward_stamps: list[str] = field(default_factory=list)
    # captures whose pose or joints came from a sample further than the sync tolerance
    # (outside the sampled span, or between samples that cannot be blended), said
    far_samples: list[str] = field(default_factory=list)
    far_counts: dict[str, int] = field(default_factory=lambda: {"pose": 0, "joints": 0})
    # each camera's position in the pose frame (pi_camera_link) as the recording's tf has
    # it, from its images' frame_id: what the array geometry's offsets should be
    camera_offsets: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    # median receive delay (log time less header stamp, s) per source, and the messages
    # whose header had no stamp (placed at their log time), per source
    stamp_delays_s: dict[str, float] = field(default_factory=dict)
    unstamped: dict[str, int] = field(default_factory=dict)
    # logged messages beside another of their topic in one capture's window (the nearest
    # to the capture is used), and each logged message's time less its capture's
    extra_logged: int = 0
    logged_lag_ns: list[int] = field(default_factory=list)
    frame_period_ns: int = 0  # each camera's median time between images (0: unknown)
    # static transforms of the pose chain published again with another value (each capture
    # takes the value recorded last before it), said
    static_changes: list[str] = field(default_factory=list)
    sync_tolerance_s: float = 0.0  # the rig's
    # MCAP chunks read without a CRC to verify them against (their writer computed none)
    unverified_chunks: int = 0
    # tf samples of the pose chain, or joint states, at a time already held with another
    # value: ignored, the first kept (as tf2 does), said
    repeated_stamps: int = 0

    @property
    def tolerance_share(self) -> float:
        """The sync tolerance as a share of the cameras' frame period (NaN if unknown):
        above ``MIXABLE_SHARE``, images of two cameras that missed neighbouring captures
        can pair."""
        return (
            self.sync_tolerance_s * 1e9 / self.frame_period_ns if self.frame_period_ns else math.nan
        )

    @property
    def clock_offset_s(self) -> float:
        """The cameras' median receive delay less that of the pose source (tf or the pose
        topic) or of the joint states, whichever differs more; NaN when unknown. Far from
        0 (``CLOCK_TOLERANCE_S``), the cameras stamp with another clock."""
        delays = self.stamp_delays_s
        if "cameras" not in delays:
            return math.nan
        cam = delays["cameras"]
        others = [cam - delays[k] for k in ("tf", "pose topic", "joint states") if k in delays]
        return max(others, key=abs) if others else math.nan

    @property
    def logged_late(self) -> int:
        """Steps whose logged values came later than the sync tolerance after the capture."""
        return sum(lag > self.sync_tolerance_s * 1e9 for lag in self.logged_lag_ns)

    def check_notes(self) -> dict[str, list[str]]:
        """What a trial's notes must say of its import, by the ``doctor`` check that shows
        it: cameras read from more than one kind of topic (cameras), cameras on another
        clock and messages without a stamp (clocks), logged values extra or late
        (logged-timing), a stream whose stamps went back or a sync tolerance wide for the
        frame period (sync), a static transform of the pose chain published again with
        another value (pose-sync)."""
        mixed = RigProfile.mixed_sources(self.camera_sources)
        notes: dict[str, list[str]] = {
            "cameras": [mixed] if mixed else [],
            "clocks": [],
            "logged-timing": [],
            "sync": list(self.backward_stamps),
            "pose-sync": list(self.static_changes),
        }
        if abs(off := self.clock_offset_s) > CLOCK_TOLERANCE_S:
            said = ", ".join(f"{k} {v:.3g} s" for k, v in self.stamp_delays_s.items())
            notes["clocks"].append(
                f"the cameras' stamps are {off:+.3g} s off the pose's or joints' clock "
                f"(median receive delays: {said}): poses and joints looked up at the "
                "cameras' stamps are of another time"
            )
        if self.unstamped:
            said = ", ".join(f"{k} {n}" for k, n in sorted(self.unstamped.items()))
            notes["clocks"].append(
                f"message(s) without a header stamp, placed at their receive time: {said}"
            )
        if self.repeated_stamps:
            notes["pose-sync"].append(
                f"{self.repeated_stamps} tf or joint-state sample(s) at a time already held, "
                "with another value: ignored, the first kept (as tf2 does)"
            )
        if self.extra_logged:
            notes["logged-timing"].append(
                f"{self.extra_logged} logged message(s) beside another for the same capture, "
                "not used (the one nearest the capture is)"
            )
        if late := self.logged_late:
            lags = np.asarray(self.logged_lag_ns, float) / 1e9
            notes["logged-timing"].append(
                f"{late} step(s) with logged values from later than the sync tolerance after "
                f"their capture (median {np.median(lags):.3g} s, up to {lags.max():.3g} s): "
                "stamped after the move? They may be of the view before that capture's"
            )
        if (share := self.tolerance_share) > MIXABLE_SHARE:
            notes["sync"].append(
                f"the rig's sync tolerance ({self.sync_tolerance_s:g} s) is {share:.2g} of the "
                f"cameras' frame period ({self.frame_period_ns / 1e6:.1f} ms): images of two "
                "cameras that missed neighbouring captures can pair"
            )
        return notes


@dataclass
class _Stream:
    kind: str  # "camera" or "label"
    camera: int


@dataclass
class _Reading:
    """The state of one pass over a recording (``RecordingTrial.steps``)."""

    streams: dict[str, _Stream]  # synchronised topic -> what it carries
    order: list[str]  # the synchronised topics, in the synchroniser's stream order
    sync: ApproximateSync
    index: dict[str, int] = field(default_factory=dict)  # topic -> its stream in ``sync``
    tf: TfBuffer = field(default_factory=TfBuffer)
    joints: JointStates = field(default_factory=JointStates)
    clocks: Clocks = field(default_factory=Clocks)
    logged: list[tuple[int, str, Any]] = field(default_factory=list)  # (stamp, topic, msg)
    pending: list[Capture] = field(default_factory=list)  # captures not yet made steps
    frames: dict[int, str] = field(default_factory=dict)  # camera -> its images' frame_id
    frame_times: dict[int, list[int]] = field(default_factory=dict)  # camera -> image times
    latest: dict[str, int] = field(default_factory=dict)  # topic -> latest stamp pushed


def _frame_id(msg: Any) -> str:
    header = getattr(msg, "header", None)
    return str(getattr(header, "frame_id", "") or "")


class RecordingTrial(TrialSource):
    """A recording read against a rig profile: trial header now, Steps streamed."""

    def __init__(
        self, path: str | Path, rig: RigProfile, overrides: dict[str, Any] | None = None
    ) -> None:
        self.path, self.rig, self.rig_name = Path(path), rig, rig.name
        self.geometry = get_geometry(rig.geometry)
        self.recording: Recording = open_recording(self.path, msg_texts(rig))
        self.meta = self._metadata(overrides or {})
        self.trial_id = str(self.meta.get("trial_id") or self.path.stem)
        if "method" not in self.meta:  # said in the trial's notes and by replay's warning
            self._note("method 3dmts assumed")
            self.meta.setdefault("assumed", {})["method"] = "3dmts"
        self.method = str(self.meta.get("method", "3dmts"))
        if self.method not in METHODS:
            raise MtsError(f"{self.path}: trial method {self.method!r} is not one of {METHODS}")
        self.condition = dict(self.meta.get("condition", {}))
        self.report = ImportReport()

    def _metadata(self, overrides: dict[str, Any]) -> dict[str, Any]:
        meta = dict(self.recording.info.metadata)
        topic = self.rig.trial_topic
        if topic and topic in self.recording.info.topics:
            docs: list[dict[str, Any]] = []
            for m in self.recording.messages([topic]):
                try:
                    doc = json.loads(m.msg.data)
                except (json.JSONDecodeError, AttributeError) as err:
                    raise MtsError(
                        f"{self.path}: {topic}: trial metadata is not JSON: {err}"
                    ) from None
                if not isinstance(doc, dict):
                    raise MtsError(f"{self.path}: {topic}: trial metadata must be a JSON object")
                if doc not in docs:
                    docs.append(doc)
            if len(docs) > 1:  # bags merged, or a session recorded whole: one trial from all
                ids = ", ".join(str(d.get("trial_id", "?")) for d in docs[:3])
                raise MtsError(
                    f"{self.path}: {topic}: {len(docs)} different trial records ({ids}"
                    f"{', ...' if len(docs) > 3 else ''}): the recording holds several trials, "
                    "which would be scored as one; give one recording per trial"
                )
            meta.update(docs[0] if docs else {})
        meta.update({k: v for k, v in overrides.items() if k != "condition"})
        if "condition" in overrides:
            meta["condition"] = {**meta.get("condition", {}), **overrides["condition"]}
        return meta

    def camera_topics(self) -> list[str]:
        """The topic carrying each camera (first candidate with messages); MtsError if
        missing."""
        info = self.recording.info
        chosen, missing = self.rig.find_cameras(info.published())
        if missing:
            cands = self.rig.camera_candidates(missing[0])
            empty = " with messages" if any(t in info.topics for t in cands) else ""
            raise MtsError(
                f"{self.path}: camera(s) {missing} missing: no {' or '.join(cands)}{empty} "
                f"(rig {self.rig.name})"
            )
        shared = self.rig.shared_topics(chosen)
        if shared:
            raise MtsError(f"{self.path}: {shared} (rig {self.rig.name})")
        return list(chosen.values())

    def _streams(self) -> dict[str, _Stream]:
        """The synchronised topics: the cameras, and their label images where every camera
        has a label topic with messages (a label topic without any would drop every
        capture: its labels are then not read, and the notes say so)."""
        streams = {t: _Stream("camera", i) for i, t in enumerate(self.camera_topics())}
        info = self.recording.info
        topics = [self.rig.topic("label_topic", i) for i in range(self.rig.n_cameras)]
        labels = [t for t in topics if t is not None and t in info.topics]
        if len(labels) < len(topics):
            return streams
        published = info.published()
        if empty := [t for t in labels if t not in published]:
            self._note(f"label topic(s) {', '.join(empty)} hold no messages: labels not read")
            return streams
        streams.update({t: _Stream("label", i) for i, t in enumerate(labels)})
        return streams

    def _decode(self, s: _Stream, m: Message) -> Any:
        where = _Where(self.path, m.topic, m.log_ns)
        if s.kind == "label":
            return rotate(label_image(m.msg, where), self.rig.rotate)
        if m.msgtype.endswith("CompressedImage"):
            rgb, data, fmt = compressed_rgb(m.msg, where)
            keep = self.rig.rotate == 0  # encoded bytes only when they show what we show
            return rotate(rgb, self.rig.rotate), data if keep else None, fmt if keep else None
        if self.rig.bgr_encodings is None and m.msg.encoding in DEFAULT_BGR:
            self._assume_bgr(str(m.msg.encoding))
        return raw_rgb(m.msg, self.rig.bgr, where, self.rig.rotate), None, None

    def _note(self, text: str) -> None:
        """Add ``text`` to the trial's notes, once (a pass may come upon it again)."""
        notes = self.meta.get("notes", [])
        if text not in notes:
            self.meta["notes"] = [*notes, text]

    def _assume_bgr(self, encoding: str) -> None:
        """Say once that images of an encoding without a channel order were read as BGR."""
        assumed = self.meta.setdefault("assumed", {})
        key = f"{encoding} channel order"
        if key not in assumed:
            assumed[key] = "BGR (the rig profile does not say: bgr_encodings)"
            self._note(f"{encoding} images read as BGR")

    def steps(self) -> Iterator[Step]:
        """Stream the trial's Steps in time order."""
        r = self._begin()
        k, n_logged = 0, 0
        for m in self.recording.messages(self._watched(r.order)):
            try:  # a message of another type than the rig profile reads there: one line
                self._take(r, m)
            except (AttributeError, TypeError) as err:
                raise MtsError(
                    f"{_Where(self.path, m.topic, m.log_ns)}: a {m.msgtype} is not what the rig "
                    f"profile reads there: {type(err).__name__}: {err}"
                ) from None
            while len(r.pending) > 1 and self._ready(r.pending[0], r.tf, r.joints):
                step = self._step(k, r.pending.pop(0), r.pending[0].t_ns, r)
                if step is not None:
                    k, n_logged = k + 1, n_logged + (step.logged is not None)
                    yield step
        r.pending += r.sync.flush()
        self.report.sync = r.sync.finish()
        self.report.dropped_captures = self._incomplete(r.order, r.streams, self.report.sync)
        while r.pending:
            cap = r.pending.pop(0)
            t_next = r.pending[0].t_ns if r.pending else NEVER
            step = self._step(k, cap, t_next, r)
            if step is not None:
                k, n_logged = k + 1, n_logged + (step.logged is not None)
                yield step
        self._finish(r, k, n_logged)

    def _begin(self) -> _Reading:
        """A fresh pass: the streams synchronised (cameras, then label images) and the
        report it fills."""
        streams = self._streams()
        order = list(streams)
        cameras = [t for t in order if streams[t].kind == "camera"]
        self.report = ImportReport(
            camera_topics=cameras,
            camera_sources=self.rig.camera_sources(dict(enumerate(cameras))),
            sync_tolerance_s=self.rig.sync_tolerance,
        )
        sync = ApproximateSync(len(order), int(self.rig.sync_tolerance * 1e9))
        return _Reading(streams, order, sync, {topic: i for i, topic in enumerate(order)})

    def _watched(self, order: list[str]) -> set[str]:
        """The topics a pass reads: the synchronised ones, tf, and the rig's others."""
        rig = self.rig
        others = (rig.joint_states, rig.logged_topic, rig.controller_topic, rig.truth_topic)
        return (
            set(order) | {"/tf", "/tf_static"} | {t for t in (*others, rig.pose.get("topic")) if t}
        )

    def _take(self, r: _Reading, m: Message) -> None:
        """One message into the pass: an image to the synchroniser, a transform or pose
        to tf, joint states, or a logged value kept for its capture."""
        if (s := r.streams.get(m.topic)) is not None:
            self._image(r, s, m)
        elif m.topic in ("/tf", "/tf_static"):
            if m.topic == "/tf":
                r.clocks.tf(m.msg, m.log_ns)
            r.tf.add_message(m.msg, m.topic == "/tf_static", m.log_ns)
        elif m.topic == self.rig.pose.get("topic"):
            pose = m.msg.pose
            t = r.clocks.stamp("pose topic", m.msg, m.log_ns)
            r.tf.add_transform(
                "pose_parent",
                "pose_child",
                t,
                pose.position,
                pose.orientation,
                static=False,
                topic=m.topic,
            )
        elif m.topic == self.rig.joint_states:
            self._add_joints(r.joints, m, r.clocks.stamp("joint states", m.msg, m.log_ns))
        else:
            r.logged.append((r.clocks.stamp("logged", m.msg, m.log_ns), m.topic, m.msg))

    def _image(self, r: _Reading, s: _Stream, m: Message) -> None:
        """A camera or label image to the synchroniser at its stamp; one stamped before
        its topic's latest is counted and not used."""
        if s.kind == "camera" and s.camera not in r.frames:
            r.frames[s.camera] = _frame_id(m.msg)
        t = r.clocks.stamp("cameras" if s.kind == "camera" else s.kind, m.msg, m.log_ns)
        if s.kind == "camera":
            r.frame_times.setdefault(s.camera, []).append(t)
        if t < r.latest.get(m.topic, t):
            self.report.backward_stamps.append(
                f"{m.topic} stamped t={t / 1e9:.3f} s after t="
                f"{r.latest[m.topic] / 1e9:.3f} s (its stamps went back): not used"
            )
            return
        r.latest[m.topic] = t
        r.pending += r.sync.push(r.index[m.topic], t, self._decode(s, m))

    def _finish(self, r: _Reading, k: int, n_logged: int) -> None:
        """The report of a finished pass (steps, timing, frames and offsets); a trial
        without one complete capture is an error."""
        self.report.steps = k
        self.report.unverified_chunks = self.recording.unverified_chunks
        self.report.unlogged_steps = k - n_logged if n_logged else 0
        self.report.joint_sets = len(r.joints.sets)
        self.report.camera_offsets = self._camera_offsets(r.tf, r.frames)
        self.report.stamp_delays_s = r.clocks.median_delays_s()
        periods = [np.diff(sorted(v)) for v in r.frame_times.values() if len(v) > 1]
        if periods:
            self.report.frame_period_ns = int(np.median(np.concatenate(periods)))
        self.report.unstamped = dict(r.clocks.unstamped)
        if k == 0:
            raise MtsError(
                f"{self.path}: no complete array capture (rig {self.rig.name}, "
                f"tolerance {self.rig.sync_tolerance} s)"
            )
        chain = self._pose_tf(r.tf.chain, *self._pose_frames()) or []
        self.report.static_changes = [
            r.tf.static_changed[f] for f in chain if f in r.tf.static_changed
        ]
        tf_repeated = sum(r.tf.repeated.get(f, 0) for f in chain[:-1])
        self.report.repeated_stamps = tf_repeated + r.joints.repeated

    def _incomplete(
        self, order: list[str], streams: dict[str, _Stream], stats: SyncStats
    ) -> list[str]:
        """Each capture the synchroniser dropped because a stream had no message for it:
        its time and what was missing."""
        out = []
        for t, have in stats.incomplete(int(self.rig.sync_tolerance * 1e9)):
            missing = [order[i] for i in range(len(order)) if i not in have]
            cams = [streams[m].camera for m in missing if streams[m].kind == "camera"]
            what = f"camera(s) {cams}" if cams else ", ".join(missing)
            why = f"no {what}" if missing else "its messages formed no set within the tolerance"
            out.append(f"capture at t={t / 1e9:.3f} s dropped: {why}")
        return out

    def _camera_offsets(
        self, tf: TfBuffer, frames: dict[int, str]
    ) -> dict[int, tuple[float, float, float]]:
        """Each camera's translation from the pose frame to its images' frame in tf (the
        first sample of each edge); cameras without a frame of their own (none, or one
        another camera's images name too) or without a chain are left out."""
        if self.rig.pose.get("source") == "topic":
            return {}
        out = {}
        names = list(frames.values())
        for i, frame in frames.items():
            own = frame and names.count(frame) == 1
            try:
                lk = tf.lookup(self.rig.pose["child"], frame, 0) if own else None
            except MtsError:  # a camera frame that is no rotation: its offset unchecked
                lk = None
            if lk is not None and np.all(np.isfinite(lk.T[:3, 3])):
                out[i] = (float(lk.T[0, 3]), float(lk.T[1, 3]), float(lk.T[2, 3]))
        return out

    def _add_joints(self, joints: JointStates, m: Message, t_ns: int) -> None:
        """One JointState into ``joints``; one with names but no positions (a driver that
        publishes only velocities or efforts) is skipped, as robot_state_publisher does,
        and counted; positions that do not match the names are an error."""
        names, q = tuple(m.msg.name), np.asarray(m.msg.position, dtype=np.float64)
        if names and not q.size:
            self.report.joint_states_without_positions += 1
            return
        if q.shape != (len(names),):
            raise MtsError(
                f"{_Where(self.path, m.topic, m.log_ns)}: {len(names)} joint names but "
                f"{q.size} positions"
            )
        joints.add(t_ns, names, q)

    def _pose_frames(self) -> tuple[str, str]:
        if self.rig.pose.get("source") == "topic":
            return "pose_parent", "pose_child"
        return self.rig.pose["parent"], self.rig.pose["child"]

    def _pose_tf(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` of the pose chain; a transform in it that the tf buffer refused
        (no rotation, another parent) is one error line naming the file."""
        try:
            return fn(*args)
        except MtsError as err:
            raise MtsError(f"{self.path}: {err}") from None

    def _ready(self, cap: Capture, tf: TfBuffer, joints: JointStates) -> bool:
        latest = self._pose_tf(tf.latest_ns, *self._pose_frames())
        pose_ok = latest is not None and latest >= cap.t_ns
        joints_ok = not self.rig.joint_states or joints.reached(cap.t_ns)
        return pose_ok and joints_ok

    def _step(
        self,
        k: int,
        cap: Capture,
        t_next: int,
        r: _Reading,
    ) -> Step | None:
        t, tf, joints, logged = cap.t_ns, r.tf, r.joints, r.logged
        tol = int(self.rig.sync_tolerance * 1e9)
        mine = [(tl, topic, msg) for tl, topic, msg in logged if t - tol <= tl < t_next - tol]
        logged[:] = [x for x in logged if x[0] >= t_next - tol]
        if self.rig.steps == "logged" and not any(x[1] == self.rig.logged_topic for x in mine):
            return None
        parent, child = self._pose_frames()
        lk = self._pose_tf(tf.lookup, parent, child, t)
        where = f"{self.path}: capture at t={t / 1e9:.3f} s"
        if lk is None:
            raise MtsError(
                f"{where}: no transform {parent} -> {child} "
                f"({'pose topic' if parent == 'pose_parent' else '/tf'})"
            )
        if not np.isfinite(lk.T).all():
            src = self.rig.pose.get("topic", "/tf")
            raise MtsError(f"{where}: {src}: pose {parent} -> {child} contains NaN")
        self.report.pose_method.add(lk.method)
        self.report.pose_gap_ns = max(self.report.pose_gap_ns, lk.gap_ns)
        far = {"pose": (lk.method, lk.gap_ns)} if self._far(lk.method, lk.gap_ns) else {}
        names: tuple[str, ...] = ()
        q = np.zeros(0)
        if joints:
            (names, q), method, gap = joints.at(t)
            if not np.isfinite(q).all():
                raise MtsError(f"{where}: {self.rig.joint_states}: joint positions contain NaN")
            self.report.joint_method.add(method)
            self.report.joint_gap_ns = max(self.report.joint_gap_ns, gap)
            far |= {"joints": (method, gap)} if self._far(method, gap) else {}
        if far:
            self._note_far(t, far)
        return self._assemble(k, cap, r.order, r.streams, lk.T, names, q, mine)

    def _far(self, method: str, gap_ns: int) -> bool:
        """A lookup of a pose or joint state of another moment: the nearest sample, or one
        bridging a hole in the samples, further away than the rig's sync tolerance."""
        return method in ("nearest", "bridged") and gap_ns > self.rig.sync_tolerance * 1e9

    def _note_far(self, t_ns: int, far: dict[str, tuple[str, int]]) -> None:
        for what in far:
            self.report.far_counts[what] += 1
        phrases = []
        for method, text in (
            ("nearest", "from the nearest sample, {} ms away"),
            ("bridged", "interpolated across a hole in the samples, the nearer {} ms away"),
        ):
            mine = {w: gap for w, (m, gap) in far.items() if m == method}
            if mine:
                gap = f"{max(mine.values()) / 1e6:.1f}"
                phrases.append(f"{' and '.join(mine)} {text.format(gap)}")
        tol_ms = self.rig.sync_tolerance * 1e3
        self.report.far_samples.append(
            f"capture at t={t_ns / 1e9:.3f} s: {'; '.join(phrases)} (tolerance {tol_ms:g} ms)"
        )

    def _assemble(
        self,
        k: int,
        cap: Capture,
        order: list[str],
        streams: dict[str, _Stream],
        pose: NDArray[np.float64],
        names: tuple[str, ...],
        q: NDArray[np.float64],
        mine: list[tuple[int, str, Any]],
    ) -> Step:
        labels, images = {}, {}
        for topic, (ti, payload) in zip(order, cap.items, strict=True):
            s = streams[topic]
            if s.kind == "label":
                labels[s.camera] = payload
            else:
                images[s.camera] = (ti, payload)
        cams = [
            CameraImage(i, rgb, ti, None, data, fmt)
            for i, (ti, (rgb, data, fmt)) in sorted(images.items())
        ]
        mine = self._nearest(cap.t_ns, mine)
        truth = self._truth(mine)
        gt = GroundTruth(labels, self.meta.get("scene"), truth) if labels or truth else None
        return Step(k, cap.t_ns, tuple(cams), pose, names, q, self._logged(mine), gt)

    def _truth(self, mine: list[tuple[int, str, Any]]) -> TrueGradient | None:
        """The step's true gradient of p from the ground-truth topic (simulation), of
        ``mine``: the capture's messages, one per topic (``_nearest``)."""
        for t, topic, msg in mine:
            if topic == self.rig.truth_topic:
                try:
                    doc = json.loads(msg.data)
                    return TrueGradient(
                        float(doc["h"]), doc["grad_p"], float(doc["h_fine"]), doc["grad_p_fine"]
                    )
                except (json.JSONDecodeError, KeyError, TypeError, ValueError, MtsError) as err:
                    raise MtsError(
                        f"{self.path}: {topic} at t={t / 1e9:.3f} s: not a true-gradient "
                        f"record: {type(err).__name__}: {err}"
                    ) from None
        return None

    def _nearest(self, t_ns: int, mine: list[tuple[int, str, Any]]) -> list[tuple[int, str, Any]]:
        """Per topic, the message nearest the capture; the others of the capture's window
        are counted (``extra_logged``), and the logged topic's lag is kept."""
        chosen: dict[str, tuple[int, str, Any]] = {}
        for item in mine:
            best = chosen.get(item[1])
            if best is None or abs(item[0] - t_ns) < abs(best[0] - t_ns):
                chosen[item[1]] = item
        logs = (self.rig.logged_topic, self.rig.controller_topic)
        self.report.extra_logged += sum(x[1] in logs for x in mine) - sum(t in logs for t in chosen)
        if (log := chosen.get(str(self.rig.logged_topic))) is not None:
            self.report.logged_lag_ns.append(log[0] - t_ns)
        return list(chosen.values())

    def _logged(self, mine: list[tuple[int, str, Any]]) -> LoggedValues | None:
        """The controller's logged values of a step (the rig's logged topic, a moveToSee,
        and its controller topic, JSON), of ``mine``: each the message nearest the capture
        (``_nearest``); one that is not of that form is an error line."""
        values: dict[str, Any] = {}
        for t, topic, msg in mine:
            where = f"{self.path}: {topic} at t={t / 1e9:.3f} s"
            if topic == self.rig.logged_topic:
                try:
                    values.update(
                        pixel_sizes=msg.pixel_sizes,
                        p_ref=float(msg.ref_pixel_size),
                        pixel_sizes_unfiltered=msg.pixel_sizes_unfiltered,
                        centre_x=msg.centre_x,
                        centre_y=msg.centre_y,
                    )
                except AttributeError as err:
                    raise MtsError(f"{where}: not a moveToSee message: {err}") from None
            elif topic == self.rig.controller_topic:
                try:
                    doc = json.loads(msg.data)
                except (AttributeError, TypeError, json.JSONDecodeError) as err:
                    raise MtsError(f"{where}: controller record is not JSON: {err}") from None
                if not isinstance(doc, dict):
                    raise MtsError(f"{where}: controller record must be a JSON object")
                values.update(
                    {k: doc[k] for k in ("gradient", "pose_delta", "manipulability") if k in doc}
                )
        try:
            return LoggedValues(**values) if values else None
        except (TypeError, ValueError) as err:
            topics = ", ".join(sorted({topic for _, topic, _ in mine}))
            raise MtsError(
                f"{self.path}: {topics} at t={mine[0][0] / 1e9:.3f} s: logged values that are "
                f"not numbers: {err}"
            ) from None

    def close(self) -> None:
        self.recording.close()
