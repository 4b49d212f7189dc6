"""ROS 1-profile MCAP files, read through the mcap package (rosbags reads none): types
from the schemas they embed, topics counted over their channels, messages by log time,
and only the trial's own metadata record taken as its metadata."""

import json
import random
from pathlib import Path

import numpy as np
from mcap.writer import Writer

from mts_eval.importers.fastmsg import ImageMsg
from mts_eval.importers.mcap_reader import McapRos1Recording, mcap_trial_metadata
from mts_eval.layout import METADATA_NAME
from tests.test_importers import IMAGE_FIELDS, image_store


def _store(order=("height", "width")):
    """The typestore (sensor_msgs/Image with its two sizes in ``order``, std_msgs/String)
    and a 2 x 3 image of it."""
    fields = f"std_msgs/Header header\nuint32 {order[0]}\nuint32 {order[1]}\n{IMAGE_FIELDS}"
    return image_store(fields, [("string data", "std_msgs/msg/String")])


def _write(path: Path, store, messages, metadata=()) -> Path:
    """A ROS 1-profile MCAP file of ``messages`` ((topic, key, msgtype, log time,
    message), one channel per (topic, key): another key makes a second channel on the
    topic), in the order given, with ``metadata`` records (name, dict)."""
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=256)
        w.start(profile="ros1", library="test")
        schemas, channels = {}, {}
        for topic, key, msgtype, t, msg in messages:
            if msgtype not in schemas:
                text, _ = store.generate_msgdef(msgtype, ros_version=1)
                name = msgtype.replace("/msg/", "/")
                schemas[msgtype] = w.register_schema(name, "ros1msg", text.encode())
            if (topic, key) not in channels:
                channels[topic, key] = w.register_channel(topic, "ros1", schemas[msgtype])
            w.add_message(channels[topic, key], t, bytes(store.serialize_ros1(msg, msgtype)), t)
        for name, record in metadata:
            w.add_metadata(name, record)
        w.finish()
    return path


def _string(store, text: str):
    return store.types["std_msgs/msg/String"](data=text)


def test_an_image_defined_otherwise_than_the_standard_is_read_by_its_schema(tmp_path):
    """Only a schema that is the standard definition (its MD5 sum) is parsed directly: an
    Image whose schema lists width before height is read by its schema, 2 x 3 as written
    (the direct parser would read it 3 x 2)."""
    for order, direct in ((("width", "height"), False), (("height", "width"), True)):
        store, image = _store(order)
        path = _write(
            tmp_path / f"{order[0]}.mcap", store, [("/cam", 0, "sensor_msgs/msg/Image", 5, image)]
        )
        (m,) = McapRos1Recording(path, {}).messages({"/cam"})
        assert isinstance(m.msg, ImageMsg) == direct and (m.msg.height, m.msg.width) == (2, 3)
        assert np.array_equal(np.asarray(m.msg.data), np.arange(18))


def test_a_topic_on_two_channels_counts_the_messages_of_both(tmp_path):
    """Two publishers of one topic are two channels: the topic's count is theirs
    together (a topic counted by its last channel alone, here with none of its own
    messages, would look unpublished, and a camera on it would not be chosen)."""
    store, _ = _store()
    msgs = [("/s", 0, "std_msgs/msg/String", 10 + k, _string(store, f"a{k}")) for k in range(3)]
    msgs.append(("/s", 1, "std_msgs/msg/String", 20, _string(store, "b")))
    rec = McapRos1Recording(_write(tmp_path / "two.mcap", store, msgs), {})
    assert rec.info.topics["/s"].count == 4
    assert [m.msg.data for m in rec.messages({"/s"})] == ["a0", "a1", "a2", "b"]


def test_messages_written_out_of_log_time_order_are_read_in_it(tmp_path):
    store, _ = _store()
    times = list(range(100, 140))
    random.Random(5).shuffle(times)
    msgs = [("/s", 0, "std_msgs/msg/String", t, _string(store, str(t))) for t in times]
    got = list(McapRos1Recording(_write(tmp_path / "o.mcap", store, msgs), {}).messages({"/s"}))
    assert [m.log_ns for m in got] == sorted(times)
    assert [m.msg.data for m in got] == [str(t) for t in sorted(times)]


def test_only_the_trials_own_metadata_record_is_its_metadata(tmp_path):
    """Another tool's metadata record with a ``json`` key is not the trial's metadata."""
    store, _ = _store()
    msg = [("/s", 0, "std_msgs/msg/String", 1, _string(store, "x"))]
    other = ("other_tool", {"json": json.dumps({"trial_id": "not-mine", "method": "naive"})})
    path = _write(tmp_path / "a.mcap", store, msg, [other])
    assert mcap_trial_metadata(path) == {}
    own = (METADATA_NAME, {"json": json.dumps({"trial_id": "t7"})})
    path = _write(tmp_path / "b.mcap", store, msg, [other, own])
    assert mcap_trial_metadata(path) == {"trial_id": "t7"}
