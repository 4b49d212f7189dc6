"""``info`` (what a recording holds) and ``doctor`` (can it be replayed as a rig trial)."""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mts_eval.errors import MtsError
from mts_eval.geometry import OFFSET_TOLERANCE_MM, get_geometry
from mts_eval.importers.base import RecordingInfo
from mts_eval.importers.build import ImportReport, RecordingTrial
from mts_eval.importers.decode import compressed_rgb, raw_rgb
from mts_eval.importers.mcap_reader import chunks_without_crc, mcap_files
from mts_eval.importers.open import open_recording
from mts_eval.importers.tf import TfBuffer
from mts_eval.layout.rig import DEFAULT_BGR, RigProfile, msg_texts


@dataclass(frozen=True)
class Counted:
    """What a recording holds, counted message by message (an index or metadata.yaml may
    say otherwise: ``disagree`` lists each topic as (topic, said, counted))."""

    info: RecordingInfo
    first_ns: dict[str, int]
    last_ns: dict[str, int]
    disagree: list[tuple[str, int, int]]


def count_messages(rec: Any) -> Counted:
    """Count every topic's messages; the returned info holds those counts and times."""
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    counts: dict[str, int] = {}
    for topic, t in rec.times():
        first.setdefault(topic, t)
        last[topic] = t
        counts[topic] = counts.get(topic, 0) + 1
    said = rec.info.topics
    disagree = [
        (k, ti.count, counts.get(k, 0)) for k, ti in said.items() if ti.count != counts.get(k, 0)
    ]
    topics = {k: replace(ti, count=counts.get(k, 0)) for k, ti in said.items()}
    start, end = (min(first.values()), max(last.values())) if first else (0, 0)
    info = replace(rec.info, topics=topics, start_ns=start, end_ns=end)
    return Counted(info, first, last, disagree)


def disagreement_text(disagree: list[tuple[str, int, int]]) -> str:
    k, said, counted = disagree[0]
    more = f" (and {len(disagree) - 1} more topics)" if len(disagree) > 1 else ""
    return (
        f"the recording's index/metadata says {said} messages on {k}, it holds {counted}"
        f"{more}: counts shown are what is there"
    )


def recording_info(path: str | Path, rig: RigProfile | None = None) -> dict[str, Any]:
    """Container, storage, compression, duration and per topic: type, count, rate (Hz),
    every count as found in the messages (``count_disagreements`` when the recording's
    own index or metadata.yaml says otherwise)."""
    rec = open_recording(path, msg_texts(rig) if rig else None)
    try:
        c = count_messages(rec)
    finally:
        rec.close()
    i = c.info
    topics = []
    for name, ti in sorted(i.topics.items()):
        span = (c.last_ns.get(name, 0) - c.first_ns.get(name, 0)) / 1e9
        rate = (ti.count - 1) / span if ti.count > 1 and span > 0 else None
        topics.append({"topic": name, "type": ti.msgtype, "count": ti.count, "rate_hz": rate})
    return {
        "path": str(i.path),
        "container": i.container,
        "storage": i.storage,
        "compression": i.compression,
        "messages": i.message_count,
        "start_ns": i.start_ns,
        "end_ns": i.end_ns,
        "duration_s": i.duration_s,
        "metadata": i.metadata,
        "topics": topics,
        "count_disagreements": [
            {"topic": k, "said": said, "counted": n} for k, said, n in c.disagree
        ],
    }


@dataclass
class Check:
    """One verdict line of ``doctor``: PASS, WARN or FAIL (INFO: a fact, no verdict)."""

    name: str
    status: str
    detail: str

    def line(self) -> str:
        return f"{self.status:4s} {self.name}: {self.detail}"


def _first(rec: Any, topic: str) -> Any:
    for m in rec.messages([topic]):
        return m
    return None


IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


def camera_suggestion(topics: dict[str, Any], rig: RigProfile) -> str:
    """The recording's image topics that look like one camera per index (the rig's label
    and depth topics aside), as a ``camera_topics`` pattern."""
    labels = {rig.topic("label_topic", i) for i in range(rig.n_cameras)} | {rig.depth_topic}
    families: dict[tuple[str, str], list[int]] = {}
    for name, ti in topics.items():
        if ti.msgtype not in IMAGE_TYPES or name in labels:
            continue
        for m in re.finditer(r"\d+", name):  # each number in the name may be the index
            pattern = name[: m.start()] + "{i}" + name[m.end() :]
            families.setdefault((pattern, ti.msgtype), []).append(int(m.group()))
    (pattern, msgtype), idx = max(
        families.items(), key=lambda kv: len(kv[1]), default=(("", ""), [])
    )
    if len(idx) < 2:  # one numbered topic is no family of cameras
        images = [n for n, ti in topics.items() if ti.msgtype in IMAGE_TYPES]
        return f"; image topics here: {', '.join(images)}" if images else "; no image topics here"
    return (
        f"; this recording has {len(idx)} {msgtype.rsplit('/', 1)[-1]} topics "
        f"{pattern} (i = {min(idx)}..{max(idx)}): in a rig profile, "
        f'camera_topics = ["{pattern}"]'
    )


def joint_suggestion(topics: dict[str, Any]) -> str:
    found = [n for n, ti in topics.items() if ti.msgtype == "sensor_msgs/msg/JointState"]
    return (
        f"; JointState topics here: {', '.join(found)} (joint_states in a rig profile)"
        if found
        else ""
    )


def _camera_checks(rec: Any, rig: RigProfile) -> tuple[list[Check], bool]:
    topics = rec.info.topics
    chosen, missing = rig.find_cameras(rec.info.published())
    checks = []
    if missing:
        cands = " or ".join(rig.camera_candidates(missing[0]))
        what = "this is not a camera-array trial" if not chosen else "the array is incomplete"
        checks.append(
            Check(
                "cameras",
                "FAIL",
                f"{len(chosen)} of {rig.n_cameras} camera topics "
                f"present; missing camera(s) {missing} (e.g. {cands}): {what}"
                + camera_suggestion(topics, rig),
            )
        )
    elif shared := rig.shared_topics(chosen):
        checks.append(Check("cameras", "FAIL", shared))
    else:
        counts = sorted({topics[t].count for t in chosen.values()})
        mixed = rig.mixed_sources(rig.camera_sources(chosen))
        checks.append(
            Check(
                "cameras",
                "WARN" if mixed else "PASS",
                f"{rig.n_cameras} of {rig.n_cameras} camera "
                f"topics present ({counts[0]}-{counts[-1]} images each)"
                + (f"; {mixed}" if mixed else ""),
            )
        )
    sizes, problems = set(), []
    for t in dict.fromkeys(chosen.values()):  # a topic several cameras share: once
        m = _first(rec, t)
        where = f"{t} at t={m.log_ns / 1e9:.3f} s" if m else t
        try:
            if m is None:
                raise MtsError(f"{t}: no messages")
            if m.msgtype.endswith("CompressedImage"):
                rgb = compressed_rgb(m.msg, where)[0]
                sizes.add((rgb.shape[1], rgb.shape[0], "jpeg"))
            else:
                rgb = raw_rgb(m.msg, rig.bgr, where)
                sizes.add((rgb.shape[1], rgb.shape[0], str(m.msg.encoding)))
        except MtsError as err:
            problems.append(str(err))
    if chosen:
        if problems:
            checks.append(Check("images", "FAIL", "; ".join(problems)))
        elif len({(w, h) for w, h, _ in sizes}) > 1:  # replay refuses such a step
            checks.append(Check("images", "FAIL", f"cameras differ in size: {sorted(sizes)}"))
        else:  # encodings may differ: each decodes to RGB (a raw/JPEG mix: cameras WARNs)
            w, h, _ = next(iter(sizes))
            found = {enc for _, _, enc in sizes}
            unsaid = sorted(found & set(DEFAULT_BGR)) if rig.bgr_encodings is None else []
            detail = f"all {w}x{h}, {', '.join(sorted(found))}" + "".join(
                f"; {enc} read as BGR: the rig profile does not say (bgr_encodings)"
                for enc in unsaid
            )
            checks.append(Check("images", "WARN" if unsaid else "PASS", detail))
    return checks, not missing and not rig.shared_topics(chosen)


def _pose_check(rec: Any, rig: RigProfile) -> Check:
    topics = rec.info.topics
    if rig.pose["source"] == "topic":
        t = rig.pose["topic"]
        ok = t in topics
        return Check(
            "pose",
            "PASS" if ok else "FAIL",
            f"{t} ({topics[t].count} poses)" if ok else f"pose topic {t} missing",
        )
    tf_topics = [t for t in ("/tf", "/tf_static") if t in topics]
    if not tf_topics:
        return Check("pose", "FAIL", "no /tf or /tf_static topic")
    buf = TfBuffer()
    for m in rec.messages(tf_topics):
        if hasattr(m.msg, "transforms"):
            buf.add_message(m.msg, m.topic == "/tf_static", m.log_ns)
    parent, child = rig.pose["parent"], rig.pose["child"]
    if buf.chain(parent, child) is None:
        frames = sorted(set(buf.dynamic) | set(buf.static))
        shown = ", ".join(frames[:8]) + (" ..." if len(frames) > 8 else "")
        return Check(
            "pose",
            "FAIL",
            f"tf has no chain {parent} -> {child} (child frames present: {shown or 'none'})",
        )
    return Check("pose", "PASS", f"tf chain {parent} -> {child}")


def _integrity(path: Path, storage: str) -> str | None:
    """What a read cannot verify: a storage without checksums, or MCAP chunks written
    without a CRC (those that have one are verified on every read)."""
    if "mcap" not in storage:
        return (
            f"{storage} stores no checksums: corrupted image bytes cannot be detected "
            "(MCAP chunk CRCs are verified on every read)"
        )
    try:
        counts = [chunks_without_crc(f) for f in mcap_files(path)]
    except MtsError as err:
        return f"the chunks' CRCs could not be read: {err}"
    chunks, missing = sum(c[0] for c in counts), sum(c[1] for c in counts)
    if not missing:
        return None
    return (
        f"{missing} of {chunks} MCAP chunk(s) carry no CRC (the writer computed none): "
        "corrupted bytes in them cannot be detected"
    )


def doctor(path: str | Path, rig: RigProfile) -> list[Check]:
    """Every check that applies; FAIL in any means the trial cannot be replayed."""
    try:
        rec = open_recording(path, msg_texts(rig))
    except MtsError as err:
        return [Check("open", "FAIL", str(err))]
    try:
        counted = count_messages(rec)
    except MtsError as err:
        rec.close()
        return [Check("open", "FAIL", str(err))]
    rec.info = counted.info  # what is there, not what an index says
    checks = [
        Check(
            "open",
            "PASS",
            f"{rec.info.container}, {rec.info.storage}, "
            f"compression {rec.info.compression}, {rec.info.message_count} messages, "
            f"{rec.info.duration_s:.2f} s",
        )
    ]
    if counted.disagree:
        checks.append(Check("counts", "WARN", disagreement_text(counted.disagree)))
    integrity = _integrity(Path(path), rec.info.storage)
    if integrity:
        checks.append(Check("integrity", "INFO", integrity))
    try:
        if rec.info.message_count == 0:
            return [*checks, Check("messages", "FAIL", "the recording holds no messages")]
        cam_checks, cams_ok = _camera_checks(rec, rig)
        checks += cam_checks
        checks.append(_pose_check(rec, rig))
        js = rig.joint_states
        checks.append(
            Check("joints", "PASS", f"{js} ({rec.info.topics[js].count} states)")
            if js and js in rec.info.topics
            else Check(
                "joints",
                "WARN",
                f"{f'no {js}' if js else 'the rig names no joint states'}: m(q) cannot be "
                "recomputed" + joint_suggestion(rec.info.topics),
            )
        )
        if cams_ok and all(c.status != "FAIL" for c in checks):
            checks += _import_checks(path, rig)
    except MtsError as err:
        checks.append(Check("read", "FAIL", str(err)))
    finally:
        rec.close()
    return checks


def _import_checks(path: str | Path, rig: RigProfile) -> list[Check]:
    """Import the whole trial: sync statistics, gaps, and any decode or pose error."""
    src = RecordingTrial(path, rig)
    times: list[int] = []
    try:
        for step in src.steps():
            times.append(step.t_ns)
    except MtsError as err:
        return [Check("import", "FAIL", str(err))]
    finally:
        src.close()
    rep = src.report
    sync = rep.sync
    assert sync is not None
    dropped = sum(sync.dropped)
    text = (
        f"{sync.captures} captures, {dropped} unmatched images, max spread "
        f"{sync.max_spread_ns / 1e6:.1f} ms (tolerance {rig.sync_tolerance * 1e3:.0f} ms)"
    )
    said = rep.check_notes()
    text = "; ".join([text, *said["sync"]])
    out = [Check("sync", "WARN" if dropped or said["sync"] else "PASS", text)]
    gaps = np.diff(times) if len(times) > 1 else np.zeros(0)
    if gaps.size:
        med, worst = float(np.median(gaps)), float(gaps.max())
        out.append(
            Check(
                "gaps",
                "WARN" if worst > 3 * med else "PASS",
                f"capture period median {med / 1e6:.1f} ms, longest {worst / 1e6:.1f} ms",
            )
        )
    for name, what, methods, gap in (
        ("pose-sync", "pose", rep.pose_method, rep.pose_gap_ns),
        ("joint-sync", "joints", rep.joint_method, rep.joint_gap_ns),
    ):
        far = rep.far_counts[what]
        if methods:
            text = f"{what} {'/'.join(sorted(methods))}, largest gap {gap / 1e6:.1f} ms"
            if what == "joints" and rep.joint_sets > 1:
                text += f"; {rep.joint_sets} sets of joint names merged by name"
            if what == "joints" and rep.joint_states_without_positions:
                text += (
                    f"; {rep.joint_states_without_positions} message(s) with names but no "
                    "positions skipped"
                )
            if far:
                text += f"; {far} capture(s) from a sample further than the tolerance"
            notes = said.get(name, [])
            text = "; ".join([text, *notes])
            out.append(Check(name, "WARN" if far or notes else "PASS", text))
    if rep.unlogged_steps:
        out.append(
            Check(
                "logged-steps",
                "WARN",
                f"{rep.unlogged_steps} of {rep.steps} steps without the controller's logged "
                f"values ({rig.logged_topic}): captures while the arm moved? Replay takes "
                'every capture as a step unless the rig profile says steps = "logged"',
            )
        )
    out.append(_camera_frames_check(rep.camera_offsets, src.meta.get("geometry") or rig.geometry))
    if rep.logged_lag_ns:
        out.append(_logged_timing_check(rep, said["logged-timing"]))
    return [*out, _clock_check(rep, said["clocks"])]


def _logged_timing_check(rep: ImportReport, said: list[str]) -> Check:
    """How long after their captures the controller's values were logged, and what the
    import must say of that (``ImportReport.check_notes``)."""
    lags = np.asarray(rep.logged_lag_ns, float) / 1e6
    text = (
        f"logged values a median {np.median(lags):.1f} ms after their capture, at most "
        f"{lags.max():.1f} ms"
    )
    return Check("logged-timing", "WARN" if said else "PASS", "; ".join([text, *said]))


def _clock_check(rep: ImportReport, said: list[str]) -> Check:
    """The sources' median receive delays (cameras on the pose's and joints' clock show
    about the same), and what the import must say of them."""
    delays = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in rep.stamp_delays_s.items())
    text = "; ".join([f"median receive delays: {delays or 'none stamped'}", *said])
    verdict = "WARN" if said else "PASS" if np.isfinite(rep.clock_offset_s) else "INFO"
    return Check("clocks", verdict, text)


def _camera_frames_check(recorded: dict[int, tuple[float, float, float]], spec: str) -> Check:
    """Where the recording's tf puts each camera against the array geometry the trial is
    replayed with by default (its recorded one, else the rig's)."""
    errors = get_geometry(spec).offset_errors_mm(recorded)
    if not errors:
        return Check("camera-frames", "INFO", "tf places no camera frame: offsets unchecked")
    worst = max(errors, key=errors.__getitem__)
    text = (
        f"{len(errors)} camera frame(s) in tf, at most {errors[worst]:.1f} mm from geometry "
        f"{spec}'s offsets"
    )
    if errors[worst] <= OFFSET_TOLERANCE_MM:
        return Check("camera-frames", "PASS", text)
    where = ", ".join(f"{v:+.4f}" for v in recorded[worst])
    return Check(
        "camera-frames",
        "WARN",
        f"{text} (camera {worst} at ({where}) m): the gradient would use offsets where "
        "the images were not taken; give the geometry that matches",
    )


def checks_json(checks: list[Check]) -> list[dict[str, str]]:
    return [asdict(c) for c in checks]
