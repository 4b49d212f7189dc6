"""Write a model Trial as the real rig records it (rig-harvey-2019.md), in four formats.

Topics: ``/pi_camera_<i>/rgb_image`` (8UC3 holding BGR, rotated as the rig's cameras were)
or ``/pi_camera_<i>/image_raw/compressed`` (JPEG); ``/pi_camera_<i>/labels`` (ground-truth
label images, mono8); the naive baseline's depth (32FC1, metres; the simulated RGB-D
camera is the reference camera, so the image has that camera's frame and rotation);
``/tf`` (base -> pi_camera_link at every capture) and ``/tf_static`` (pi_camera_link ->
pi_camera_<i>); ``/joint_states``;
``/move_to_see_data`` (moveToSee); ``/mts/controller`` (std_msgs/String JSON: gradient,
pose delta, m); ``/mts/ground_truth`` (std_msgs/String JSON: the true gradient of p, see
``truth_json``). Trial metadata goes where each format keeps it: ``/mts/trial`` (ROS 1 bag),
rosbag2 ``custom_data`` and an MCAP metadata record ``mts_trial``.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

from mts_eval.errors import MtsError
from mts_eval.geometry import ArrayGeometry
from mts_eval.layout import METADATA_NAME
from mts_eval.layout.rig import RigProfile, msg_texts
from mts_eval.layout.typestore import typestore_with
from mts_eval.model import Trial, TrueGradient
from mts_eval.transforms import matrix_to_quat

FORMATS = ("ros1", "ros2-mcap", "ros2-sqlite3", "mcap", "mcap-ros1")
MOVE_TO_SEE = "move_to_see_msgs/msg/moveToSee"


def _store(ros1: bool, rig: RigProfile) -> Any:
    """The typestore the rig's recordings are written with (the importer's own)."""
    return typestore_with(msg_texts(rig), ros1)


class _Msgs:
    """Message constructors for one typestore (ROS 1 headers carry a seq)."""

    def __init__(self, store: Any, ros1: bool) -> None:
        self.T, self.ros1 = store.types, ros1

    def header(self, t_ns: int, frame: str) -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](
            sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
        )
        H = self.T["std_msgs/msg/Header"]
        return (
            H(seq=0, stamp=stamp, frame_id=frame) if self.ros1 else H(stamp=stamp, frame_id=frame)
        )

    def image(self, t: int, frame: str, arr: np.ndarray, encoding: str) -> Any:
        a = np.ascontiguousarray(arr)
        h, w = a.shape[:2]
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t, frame),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=a.nbytes // h,
            data=a.view(np.uint8).reshape(-1),
        )

    def compressed(self, t: int, frame: str, data: bytes) -> Any:
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(t, frame), format="jpeg", data=np.frombuffer(data, np.uint8)
        )

    def tf(self, t: int, parent: str, child: str, T: np.ndarray) -> Any:
        V, Q = self.T["geometry_msgs/msg/Vector3"], self.T["geometry_msgs/msg/Quaternion"]
        x, y, z, w = matrix_to_quat(T[:3, :3])
        tr = self.T["geometry_msgs/msg/Transform"](
            translation=V(x=T[0, 3], y=T[1, 3], z=T[2, 3]), rotation=Q(x=x, y=y, z=z, w=w)
        )
        ts = self.T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child, transform=tr
        )
        return ts

    def tf_message(self, transforms: list[Any]) -> Any:
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def joints(self, t: int, names: tuple[str, ...], q: np.ndarray) -> Any:
        z = np.zeros(0)
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(t, ""),
            name=list(names),
            position=np.asarray(q, float),
            velocity=z,
            effort=z,
        )

    def string(self, text: str) -> Any:
        return self.T["std_msgs/msg/String"](data=text)

    def move_to_see(self, t: int, lv: Any, n: int) -> Any:
        def arr(v: Any) -> np.ndarray:
            return np.zeros(0) if v is None else np.asarray(v, float)

        return self.T[MOVE_TO_SEE](
            header=self.header(t, "/move_to_see"),
            nCameras=n,
            centre_x=arr(lv.centre_x),
            centre_y=arr(lv.centre_y),
            ref_pixel_size=float(lv.p_ref or 0.0),
            pixel_sizes=arr(lv.pixel_sizes),
            pixel_sizes_unfiltered=arr(lv.pixel_sizes_unfiltered),
        )


def trial_messages(
    trial: Trial,
    rig: RigProfile,
    geometry: ArrayGeometry,
    msgs: _Msgs,
    meta: dict[str, Any],
    compressed: bool,
    with_trial_topic: bool,
):
    """(topic, msgtype, t_ns, message) in time order: the whole trial in the rig layout."""
    unrot = (-rig.rotate // 90) % 4
    parent, child = rig.pose["parent"], rig.pose["child"]
    t0 = trial.steps[0].t_ns if trial.steps else 0
    if with_trial_topic and rig.trial_topic:
        yield rig.trial_topic, "std_msgs/msg/String", t0, msgs.string(json.dumps(meta))
    statics = [
        msgs.tf(t0, child, f"pi_camera_{i}", _translation(v))
        for i, v in enumerate(geometry.offsets)
    ]
    yield "/tf_static", "tf2_msgs/msg/TFMessage", t0, msgs.tf_message(statics)
    for step in trial.steps:
        t = step.t_ns
        yield (
            "/tf",
            "tf2_msgs/msg/TFMessage",
            t,
            msgs.tf_message([msgs.tf(t, parent, child, np.asarray(step.ee_pose))]),
        )
        if step.joint_names and rig.joint_states:
            yield (
                rig.joint_states,
                "sensor_msgs/msg/JointState",
                t,
                msgs.joints(t, step.joint_names, step.joint_positions),
            )
        for im in step.images:
            frame = f"/pi_camera_{im.index}"
            bgr = np.ascontiguousarray(np.rot90(im.rgb, unrot)[..., ::-1])
            if compressed:
                _, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
                yield (
                    rig.camera_candidates(im.index)[1],
                    "sensor_msgs/msg/CompressedImage",
                    t,
                    msgs.compressed(t, frame, jpg.tobytes()),
                )
            else:
                yield (
                    rig.camera_candidates(im.index)[0],
                    "sensor_msgs/msg/Image",
                    t,
                    msgs.image(t, frame, bgr, "8UC3"),
                )
            if im.depth is not None and rig.depth_topic:
                yield (
                    rig.depth_topic,
                    "sensor_msgs/msg/Image",
                    t,
                    msgs.image(t, frame, np.rot90(im.depth, unrot).astype(np.float32), "32FC1"),
                )
        if step.ground_truth and rig.label_topic:
            for i, lab in sorted(step.ground_truth.labels.items()):
                yield (
                    rig.topic("label_topic", i),
                    "sensor_msgs/msg/Image",
                    t,
                    msgs.image(t, f"/pi_camera_{i}", np.rot90(lab, unrot), "mono8"),
                )
        lv = step.logged
        if lv is not None and rig.logged_topic:
            yield rig.logged_topic, MOVE_TO_SEE, t, msgs.move_to_see(t, lv, geometry.n_cameras)
        if lv is not None and rig.controller_topic:
            doc = {
                k: np.asarray(getattr(lv, k)).tolist()
                for k in ("gradient", "pose_delta", "manipulability")
                if getattr(lv, k) is not None
            }
            if doc:
                yield (
                    rig.controller_topic,
                    "std_msgs/msg/String",
                    t,
                    msgs.string(json.dumps({"step": step.index, **doc})),
                )
        truth = step.ground_truth.true_gradient if step.ground_truth else None
        if truth is not None and rig.truth_topic:
            yield (
                rig.truth_topic,
                "std_msgs/msg/String",
                t,
                msgs.string(truth_json(step.index, truth)),
            )


def truth_json(index: int, truth: TrueGradient) -> str:
    """The ground-truth topic's JSON: ``{"step", "h", "grad_p", "h_fine", "grad_p_fine"}``
    (metres; grad p per metre in the reference-camera frame, see mts_eval.sim.truth)."""
    return json.dumps(
        {
            "step": index,
            "h": truth.h,
            "grad_p": truth.grad_p.tolist(),
            "h_fine": truth.h_fine,
            "grad_p_fine": truth.grad_p_fine.tolist(),
        }
    )


def _translation(v: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = v
    return T


def write_trial(
    path: Path,
    fmt: str,
    trial: Trial,
    rig: RigProfile,
    geometry: ArrayGeometry,
    meta: dict[str, Any],
    compressed: bool = False,
) -> Path:
    """Write ``trial`` to ``path`` in ``fmt`` (one of FORMATS); returns the path written."""
    if fmt not in FORMATS:
        raise MtsError(f"unknown recording format {fmt!r}; known: {', '.join(FORMATS)}")
    ros1 = fmt in ("ros1", "mcap-ros1")
    store = _store(ros1, rig)
    stream = trial_messages(
        trial, rig, geometry, _Msgs(store, ros1), meta, compressed, with_trial_topic=fmt == "ros1"
    )
    writer = {
        "ros1": _write_ros1,
        "ros2-mcap": _write_ros2,
        "ros2-sqlite3": _write_ros2,
        "mcap": _write_mcap,
        "mcap-ros1": _write_mcap,
    }[fmt]
    writer(Path(path), fmt, store, stream, meta)
    return Path(path)


def _pump(
    stream: Any,
    add: Callable[[str, str], Any],
    write: Callable[[Any, int, bytes], None],
    serialize: Callable[[Any, str], bytes],
) -> None:
    """Write every (topic, type, time, message) through one connection per topic."""
    conns: dict[str, Any] = {}
    for topic, msgtype, t, msg in stream:
        if topic not in conns:
            conns[topic] = add(topic, msgtype)
        write(conns[topic], t, serialize(msg, msgtype))


def _write_ros1(path: Path, fmt: str, store: Any, stream: Any, meta: dict[str, Any]) -> None:
    with Ros1Writer(path) as w:
        _pump(
            stream,
            lambda topic, typ: w.add_connection(topic, typ, typestore=store),
            w.write,
            store.serialize_ros1,
        )


def _write_ros2(path: Path, fmt: str, store: Any, stream: Any, meta: dict[str, Any]) -> None:
    plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
    with Ros2Writer(path, version=9, storage_plugin=plugin) as w:
        w.set_custom_data(METADATA_NAME, json.dumps(meta))
        _pump(
            stream,
            lambda topic, typ: w.add_connection(topic, typ, typestore=store),
            w.write,
            store.serialize_cdr,
        )
    if fmt == "ros2-mcap":
        fill_chunk_crcs(path / f"{path.name}.mcap")


def fill_chunk_crcs(path: Path) -> None:
    """Write each chunk's CRC into an MCAP file whose writer left it 0 ("not computed":
    rosbags' rosbag2 MCAP writer does), so that every read can verify the chunk."""
    with path.open("r+b") as fh:
        summary = make_reader(fh).get_summary()
        for index in summary.chunk_indexes if summary else []:
            head = index.chunk_start_offset + 9  # after the opcode and the record length
            start = head + 28 + 4 + len(index.compression) + 8  # times, size, crc, names
            fh.seek(start)
            unpack = DECOMPRESSORS[index.compression]
            records = unpack(fh.read(index.compressed_size), index.uncompressed_size)
            fh.seek(head + 24)
            fh.write(struct.pack("<I", zlib.crc32(records)))


def _write_mcap(path: Path, fmt: str, store: Any, stream: Any, meta: dict[str, Any]) -> None:
    ros1 = fmt == "mcap-ros1"
    serialize: Callable[[Any, str], bytes] = store.serialize_ros1 if ros1 else store.serialize_cdr
    with path.open("wb") as fh:
        w = McapWriter(fh, compression=CompressionType.ZSTD)
        w.start(profile="ros1" if ros1 else "ros2", library="mts-eval")
        channels: dict[str, int] = {}
        for topic, msgtype, t, msg in stream:
            if topic not in channels:
                text, _ = store.generate_msgdef(msgtype, ros_version=1 if ros1 else 2)
                name = msgtype.replace("/msg/", "/") if ros1 else msgtype
                sid = w.register_schema(name, "ros1msg" if ros1 else "ros2msg", text.encode())
                channels[topic] = w.register_channel(topic, "ros1" if ros1 else "cdr", sid)
            w.add_message(channels[topic], t, bytes(serialize(msg, msgtype)), t)
        w.add_metadata(METADATA_NAME, {"json": json.dumps(meta)})
        w.finish()
