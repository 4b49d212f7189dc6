"""The zero-copy reader yields exactly what rosbags yields: same messages, order, bytes."""

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer

from mts_eval.geometry import get_geometry
from mts_eval.importers import get_rig, zerocopy
from mts_eval.importers.mcap_reader import CHUNK_CRC_AT
from mts_eval.sim.recorder import write_trial
from tests.trials import make_trial

FIXTURES = Path(__file__).resolve().parents[2] / "shared" / "fixtures"
RIG = get_rig("harvey-2019")


def _mcap_package(path: Path, topics: set[str] | None) -> list:
    """The mcap package's reading of an MCAP file (or a bag folder's one MCAP file)."""
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    with files[0].open("rb") as fh:
        return [
            (c.topic, m.log_time, bytes(m.data))
            for _, c, m in make_reader(fh).iter_messages(log_time_order=True)
            if topics is None or c.topic in topics
        ]


def _both(path: Path, topics: set[str] | None = None) -> tuple[list, list | None]:
    """(reference, zero-copy) messages: rosbags' for ROS 1, the mcap package's for MCAP
    (rosbags 0.11 reads no messages from ``ros2/talker_mcap``; the mcap package does)."""
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if reader.is2 and (path.suffix == ".mcap" or any(path.glob("*.mcap"))):
            ref = _mcap_package(path, topics)
        else:
            ref = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages(conns)]
        fast = zerocopy.messages(reader, conns)
        got = None if fast is None else [(c.topic, t, bytes(raw)) for c, t, raw in fast]
    return ref, got


def _copy(src: Path, dst: Path, writer) -> Path:
    """Every message of ``src`` rewritten through ``writer`` (opened on ``dst``)."""
    with AnyReader([src]) as reader, writer as w:
        conns = {}
        for c, t, raw in reader.messages():
            if c.topic not in conns:
                conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=reader.typestore)
            w.write(conns[c.topic], t, raw)
    return dst


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("zc")
    trial = make_trial(n_steps=4, depth=True)
    geom = get_geometry("harvey-2019")
    out = {
        fmt: write_trial(tmp / f"t-{fmt}{suffix}", fmt, trial, RIG, geom, {})
        for fmt, suffix in (("ros1", ".bag"), ("ros2-mcap", ""), ("mcap", ".mcap"))
    }
    for comp in ("BZ2", "LZ4"):
        w = Ros1Writer(tmp / f"{comp}.bag")
        w.set_compression(getattr(Ros1Writer.CompressionFormat, comp))
        out[f"ros1-{comp}"] = _copy(out["ros1"], tmp / f"{comp}.bag", w)
    w2 = Ros2Writer(tmp / "msgzstd", version=9, storage_plugin=StoragePlugin.MCAP)
    w2.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    out["ros2-message-zstd"] = _copy(out["ros2-mcap"], tmp / "msgzstd", w2)
    return out


@pytest.mark.parametrize("kind", ["ros1", "ros1-BZ2", "ros1-LZ4", "ros2-mcap", "mcap"])
def test_zero_copy_equals_rosbags_on_written_recordings(recordings, kind):
    ref, got = _both(recordings[kind])
    assert got is not None, "this recording should take the zero-copy path"
    assert got == ref and len(ref) > 40


def _field(name: bytes, value: bytes) -> bytes:
    return len(name + b"=" + value).to_bytes(4, "little") + name + b"=" + value


@given(
    st.permutations(["op", "conn", "time"]),
    st.binary(min_size=1, max_size=1),
    st.binary(min_size=4, max_size=4),
    st.binary(min_size=8, max_size=8),
    st.booleans(),
)
def test_record_header_op_and_conn_as_parsed_field_by_field(order, op, conn, time, extra):
    """The header shortcut (rosbags' order op, conn, time and the C++ rosbag's sorted
    conn, op, time) gives what parsing every field gives, in any order, with any values
    and with a field more (then parsed field by field)."""
    values = {"op": op, "conn": conn, "time": time}
    head = b"".join(_field(k.encode(), values[k]) for k in order)
    head += _field(b"x", b"1") if extra else b""
    chunk = memoryview(b"\0" * 5 + head + b"\0" * 9)
    fields = zerocopy._ros1_fields(chunk[5 : 5 + len(head)])
    assert zerocopy._op_conn(chunk, 5, len(head)) == (fields[b"op"], fields[b"conn"]) == (op, conn)


def test_a_topic_subset_keeps_order_and_bytes(recordings):
    topics = {"/tf", "/pi_camera_3/rgb_image", "/joint_states"}
    for kind in ("ros1", "ros2-mcap"):
        ref, got = _both(recordings[kind], topics)
        assert got == ref and {t for t, _, _ in ref} <= topics


def test_per_message_compression_falls_back_to_rosbags(recordings):
    with AnyReader([recordings["ros2-message-zstd"]]) as reader:
        assert zerocopy.messages(reader, reader.connections) is None


@pytest.mark.skipif(not FIXTURES.exists(), reason="../shared/fixtures absent")
@pytest.mark.parametrize(
    "name",
    [
        "ros1/tf_example.bag",
        "ros1/tiny_images.bag",
        "ros1/turtlesim-lz4.bag",
        "ros2/nav2_turtlebot.mcap",
        "ros2/talker_mcap",
        "ros2/tf_example",
    ],
)
def test_zero_copy_equals_rosbags_on_real_recordings(name):
    ref, got = _both(FIXTURES / name)
    assert got is None or got == ref


def test_recordings_with_the_same_definitions_share_one_typestore(recordings, tmp_path):
    from mts_eval.importers.open import open_recording
    from mts_eval.importers.rosbags_reader import typestore_of

    typestore_of.cache_clear()
    a = open_recording(recordings["ros1"], {})
    b = open_recording(recordings["ros1-LZ4"], {})
    try:
        reader = a.recording.reader
        assert reader.typestore is b.recording.reader.typestore
        assert typestore_of.cache_info().misses == 1
        # the standard types are read directly: their definitions are parsed only if needed
        assert {"sensor_msgs/msg/Image", "tf2_msgs/msg/TFMessage"} <= reader.fast
        whole = typestore_of(reader._deferred, False)
        with AnyReader([recordings["ros1"]]) as plain:  # rosbags' own, for comparison
            assert set(plain.typestore.fielddefs) <= set(whole.fielddefs)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("kind", ["ros1", "ros2-mcap"])
def test_corrupt_chunk_data_is_one_clear_error(recordings, tmp_path, kind):
    """3000 bytes overwritten mid-file (index intact, so record headers are hit): the
    zero-copy reader stops with one MtsError naming the file, not a traceback. (Pixel bytes
    alone cannot be checked: ROS 1 bags carry no checksums.)"""
    import shutil

    from mts_eval.errors import MtsError
    from mts_eval.importers import open_trial

    src = recordings[kind]
    dst = tmp_path / src.name
    if src.is_dir():
        shutil.copytree(src, dst)
        target = next(dst.glob("*.mcap"))
    else:
        shutil.copy(src, dst)
        target = dst
    data = bytearray(target.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 3000] = b"\xff" * 3000
    target.write_bytes(bytes(data))
    trial = open_trial(dst, RIG)
    with pytest.raises(MtsError, match=str(dst.name)):
        list(trial.steps())


def _flip_first_chunk_crc(path):
    import struct

    from mcap.reader import make_reader

    with path.open("rb") as fh:
        crc_at = make_reader(fh).get_summary().chunk_indexes[0].chunk_start_offset + CHUNK_CRC_AT
    data = bytearray(path.read_bytes())
    (crc,) = struct.unpack_from("<I", data, crc_at)
    assert crc != 0, "the mcap writer stores chunk CRCs"
    struct.pack_into("<I", data, crc_at, crc ^ 1)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("fmt", ["mcap", "mcap-ros1", "ros2-mcap"])
def test_replay_refuses_an_mcap_chunk_whose_crc_fails(tmp_path, fmt):
    """Every path that reads data verifies chunk CRCs: a replay of a file with a bad chunk
    CRC fails in one line instead of replaying what the chunk holds. The simulator's
    rosbag2 MCAP bags carry CRCs too (rosbags' writer leaves them 0; before, their chunks
    could not be verified)."""
    from click.testing import CliRunner

    from mts_eval.cli import main

    name = "t" if fmt == "ros2-mcap" else "t.mcap"
    path = write_trial(
        tmp_path / name, fmt, make_trial(n_steps=3), RIG, get_geometry("harvey-2019"), {}
    )
    _flip_first_chunk_crc(path / "t.mcap" if path.is_dir() else path)
    res = CliRunner().invoke(
        main, ["replay", str(path), "--segmenter", "logged", "--out", str(tmp_path / "r")]
    )
    assert res.exit_code != 0
    text = res.output.lower()
    assert str(path).lower() in text and ("checksum" in text or "crc" in text)
    assert not (tmp_path / "r").exists()  # nothing replayed: no output folder


def test_mcap_chunk_checksums_are_verified_when_asked(recordings, tmp_path):
    """A stored chunk CRC that does not match its records: ``verify=True`` (what every
    reader of this project passes) refuses the chunk."""
    import struct

    from mts_eval.errors import MtsError
    from mts_eval.importers.open import open_recording

    path = tmp_path / "crc.mcap"
    path.write_bytes(recordings["mcap"].read_bytes())
    with AnyReader([path]) as reader:
        chunk = reader.readers[0].storage.chunks[0]
        crc_at = chunk.chunk_start_offset + CHUNK_CRC_AT
    data = bytearray(path.read_bytes())
    (crc,) = struct.unpack_from("<I", data, crc_at)
    assert crc != 0, "the mcap writer stores chunk CRCs"
    struct.pack_into("<I", data, crc_at, crc ^ 1)
    path.write_bytes(bytes(data))
    with AnyReader([path]) as reader:
        assert sum(1 for _ in zerocopy.messages(reader, reader.connections)) > 0
        with pytest.raises(ValueError, match="checksum mismatch"):
            list(zerocopy.messages(reader, reader.connections, verify=True))
    rec = open_recording(path, {})
    try:
        with pytest.raises(MtsError, match="checksum mismatch"):
            list(rec.times())
    finally:
        rec.close()


@pytest.mark.skipif(not FIXTURES.exists(), reason="../shared/fixtures absent")
def test_info_reads_the_messages_rosbags_misses():
    from mts_eval.importers.inspect import recording_info

    info = recording_info(FIXTURES / "ros2" / "talker_mcap")
    rates = {t["topic"]: t["rate_hz"] for t in info["topics"]}
    assert rates["/topic"] == pytest.approx(2.0, abs=0.05)


def _chunked_mcap(path: Path, compression: str, times: list[int] | None = None) -> list:
    """An MCAP file of 60 String messages in chunks of about 4 messages (the mcap
    package's writer, ``compression`` 'none' or 'zstd'), written at log ``times`` (in
    that order; 1000 + k by default); its chunk indexes."""
    from mcap.writer import CompressionType, Writer

    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=200, compression=CompressionType[compression.upper()])
        w.start("ros2", "test")
        schema = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        chan = w.register_channel("/s", "cdr", schema)
        for k, t in enumerate(times or range(1000, 1060)):
            text = f"message {k:02d}".encode() + b"\x00"
            data = b"\x00\x01\x00\x00" + len(text).to_bytes(4, "little") + text
            w.add_message(chan, log_time=t, data=data, publish_time=t)
        w.finish()
    with path.open("rb") as fh:
        return list(make_reader(fh).get_summary().chunk_indexes)


def test_messages_written_out_of_time_order_are_read_in_it(tmp_path):
    """MCAP lets a writer put messages in any log-time order, within a chunk and across
    chunks whose time ranges overlap: the zero-copy reader yields them by log time, as
    the mcap package does."""
    import random

    times = list(range(1000, 1060))
    random.Random(3).shuffle(times)
    _chunked_mcap(tmp_path / "s.mcap", "none", times)
    ref, got = _both(tmp_path / "s.mcap")
    assert got == ref and [t for _, t, _ in got] == sorted(times)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
@pytest.mark.parametrize(
    ("compression", "ahead"),
    [("none", "worker"), ("none", "broken worker"), ("none", ""), ("zstd", "")],
)
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_every_chunk_is_checked_before_its_messages(tmp_path, monkeypatch, compression, ahead):
    """Chunks are checked on a worker thread ahead of the reader (stored uncompressed,
    numba loaded) or as each is opened (also where the worker fails): whichever chunk k
    has a bad CRC, the read yields the messages before chunk k, none of chunk k's, and
    then fails; an intact file reads the same with and without checks."""
    import struct

    import numba  # noqa: F401  (loaded: the worker's loop may be used)

    from mts_eval.importers import crc

    if ahead == "broken worker":
        monkeypatch.setattr(crc, "_kernel", lambda: None)  # calling None fails in the thread
    made = []
    checker = crc.checker if ahead else lambda *a: None
    monkeypatch.setattr(crc, "checker", lambda *a: made.append(checker(*a)) or made[-1])
    path = tmp_path / "c.mcap"
    chunks = _chunked_mcap(path, compression)
    assert len(chunks) >= 10
    with AnyReader([path]) as reader:
        intact = [(t, bytes(raw)) for _, t, raw in zerocopy.messages(reader, reader.connections)]
        again = zerocopy.messages(reader, reader.connections, verify=True)
        assert [(t, bytes(raw)) for _, t, raw in again] == intact and len(intact) == 60
    clean = path.read_bytes()
    for k in (0, 1, len(chunks) // 2, len(chunks) - 1):
        data = bytearray(clean)
        crc_at = chunks[k].chunk_start_offset + CHUNK_CRC_AT
        struct.pack_into("<I", data, crc_at, struct.unpack_from("<I", data, crc_at)[0] ^ 1)
        path.write_bytes(bytes(data))
        seen = []
        with AnyReader([path]) as reader, pytest.raises(ValueError, match="checksum mismatch"):
            for _, t, raw in zerocopy.messages(reader, reader.connections, verify=True):
                seen.append((t, bytes(raw)))
        before = [m for m in intact if m[0] < chunks[k].message_start_time]
        assert seen == before, k
    assert all(made) and len(made) == 5 if ahead else not any(made)


def test_a_chunk_beyond_the_file_is_not_given_to_the_worker(tmp_path):
    """The worker reads memory the index points at: a chunk whose records would lie past
    the file's end is left to the reader, which refuses it in one line."""
    from types import SimpleNamespace

    path = tmp_path / "c.mcap"
    chunks = _chunked_mcap(path, "none")
    buf = memoryview(path.read_bytes())
    last = chunks[-1]
    assert zerocopy._stored(buf, last)[1] == last.compressed_size > 0
    for size in (len(buf), last.compressed_size + len(buf)):
        info = SimpleNamespace(**{**vars(last), "compressed_size": size, "uncompressed_size": size})
        assert zerocopy._stored(buf, info) == (0, 0, 0)
        with pytest.raises(ValueError, match="lies beyond the data"):
            zerocopy._unpacked(buf, info, True)
    far = SimpleNamespace(**{**vars(last), "chunk_start_offset": len(buf) - 20})
    assert zerocopy._stored(buf, far) == (0, 0, 0)


def _zero_chunk_crcs(path, n):
    """The first ``n`` chunks of an MCAP file as a writer that computes no CRC leaves them
    (0: "not computed", what rosbags' rosbag2 MCAP writer and rosbags-convert write)."""
    import struct

    with path.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    data = bytearray(path.read_bytes())
    for chunk in chunks[:n]:
        struct.pack_into("<I", data, chunk.chunk_start_offset + CHUNK_CRC_AT, 0)
    path.write_bytes(bytes(data))
    return len(chunks)


@pytest.mark.parametrize(
    ("fmt", "reader"),
    [("mcap", "zero-copy"), ("mcap-ros1", "mcap"), ("ros2-mcap", "zero-copy"), ("mcap", "rosbags")],
)
def test_a_replay_says_which_mcap_chunks_it_could_not_verify(tmp_path, monkeypatch, fmt, reader):
    """MCAP chunks whose writer computed no CRC cannot be verified: before, a replay read
    them as silently as verified ones (only doctor said so). Now each trial counts them
    (``unverified_chunks`` in trials.csv), notes them, and the replay warns in one line
    (also in run.json), on every reading path: zero-copy, the mcap package (ROS 1
    profile) and rosbags' own reader; an intact file says nothing."""
    import json

    import pandas as pd
    from click.testing import CliRunner

    from mts_eval.cli import main

    if reader == "rosbags":  # the path of split bags, per-message compression and the like
        monkeypatch.setattr(zerocopy, "messages", lambda *a, **k: None)
    name = "t" if fmt == "ros2-mcap" else "t.mcap"
    trial = make_trial(n_steps=3, size=(160, 120))  # two chunks
    path = write_trial(tmp_path / name, fmt, trial, RIG, get_geometry("harvey-2019"), {})
    file = path / "t.mcap" if path.is_dir() else path
    for zeroed in (0, 1, 2):
        assert _zero_chunk_crcs(file, zeroed) == 2
        out = tmp_path / f"r{zeroed}"
        args = ["replay", str(path), "--segmenter", "logged", "--out", str(out)]
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 0, res.output
        row = pd.read_csv(out / "trials.csv").iloc[0]
        assert row["unverified_chunks"] == zeroed
        said = [line for line in res.output.splitlines() if "carry no CRC" in line]
        warned = [w for w in json.loads((out / "run.json").read_text())["warnings"] if "CRC" in w]
        if zeroed:
            assert said == [
                f"warning: t: {zeroed} MCAP chunk(s) read carry no CRC (the writer "
                "computed none): corrupted bytes in them cannot be detected; see "
                "its notes"
            ]
            assert len(warned) == 1 and "carry no CRC" in str(row["notes"])
        else:
            assert said == warned == [] and "CRC" not in str(row["notes"])


def _string_bag(path: Path, texts: list[str], t0: int) -> Path:
    """A ROS 2 MCAP bag of std_msgs/String messages, 1 ns apart from ``t0``."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    string = store.types["std_msgs/msg/String"]
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/s", "std_msgs/msg/String", typestore=store)
        for k, text in enumerate(texts):
            w.write(conn, t0 + k, store.serialize_cdr(string(data=text), "std_msgs/msg/String"))
    return path


def test_a_split_bag_is_read_from_all_its_files(tmp_path):
    """A bag split into several MCAP files (``ros2 bag record --max-bag-size``) is read
    whole, by rosbags' reader: the zero-copy path reads a folder of one file only."""
    from ruamel.yaml import YAML

    from mts_eval.importers.open import open_recording

    bag = _string_bag(tmp_path / "bag", ["a", "b", "c"], 100)
    second = _string_bag(tmp_path / "second", ["d", "e"], 200)
    (second / "second.mcap").rename(bag / "bag_1.mcap")
    yaml = YAML()
    meta = yaml.load((bag / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"].append("bag_1.mcap")
    info["files"].append({**info["files"][0], "path": "bag_1.mcap", "message_count": 2})
    info["message_count"] = 5
    info["topics_with_message_count"][0]["message_count"] = 5
    with (bag / "metadata.yaml").open("w") as fh:
        yaml.dump(meta, fh)
    with AnyReader([bag]) as reader:
        assert zerocopy.messages(reader, reader.connections) is None
    got = [(m.log_ns, m.msg.data) for m in open_recording(bag).messages({"/s"})]
    assert got == [(100, "a"), (101, "b"), (102, "c"), (200, "d"), (201, "e")]


def test_an_mcap_chunk_that_ends_inside_a_record_is_refused(tmp_path):
    """A chunk whose last record runs past the chunk's end (its writer computed no CRC,
    so no check finds it) is refused in one line: read, that message would silently lose
    its last bytes."""
    import struct

    path = tmp_path / "c.mcap"
    first = _chunked_mcap(path, "none")[0]
    _zero_chunk_crcs(path, 1)
    data = bytearray(path.read_bytes())
    start = zerocopy._chunk_head(memoryview(data), first)[0]
    pos, end, last = start, start + first.uncompressed_size, start
    while pos < end:  # the chunk's records: opcode, length, content
        last, pos = pos, pos + 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    assert data[last] == 0x05  # a message
    struct.pack_into("<Q", data, last + 1, struct.unpack_from("<Q", data, last + 1)[0] + 3)
    path.write_bytes(bytes(data))
    with AnyReader([path]) as reader, pytest.raises(ValueError, match="ends inside a record"):
        list(zerocopy.messages(reader, reader.connections, verify=True))


def _triples(messages) -> list:
    """(topic, log time, bytes) of each (connection, log time, raw) message."""
    return [(c.topic, t, bytes(raw)) for c, t, raw in messages]


def test_a_ros1_index_entry_at_a_connection_record_reads_the_message_after_it(recordings):
    """An index offset may point at connection records written into the chunk just
    before the message (rosbags steps over them): the zero-copy reader steps over them
    too, to the same message."""
    from rosbags.rosbag1.reader import IndexData

    with AnyReader([recordings["ros1"]]) as reader:
        ref, sub = _triples(reader.messages()), reader.readers[0]
        entries = [e for idx in sub.indexes.values() for e in idx]
        chunk = min(e.chunk_pos for e in entries)
        first = min((e for e in entries if e.chunk_pos == chunk), key=lambda e: e.offset)
        assert first.offset > 0  # only connection records lie before it
        for idx in sub.indexes.values():
            idx[:] = [IndexData(e.time, e.chunk_pos, 0) if e is first else e for e in idx]
        zc = _triples(zerocopy.messages(reader, reader.connections))
        again = _triples(reader.messages())
        # the same messages (the moved entry may now sort before another of its time)
        assert sorted(zc) == sorted(again) == sorted(ref)


def test_a_ros1_index_entry_at_another_connections_message_is_refused(recordings):
    """An index entry of one topic pointing at a message of another (a corrupt index)
    is refused, not read as that topic's message."""
    with AnyReader([recordings["ros1"]]) as reader:
        sub = reader.readers[0]
        cam = next(c for c in reader.connections if c.msgtype.endswith("/Image"))
        other = next(c for c in reader.connections if c.topic == "/tf")
        sub.indexes[cam.id][0] = sub.indexes[other.id][0]._replace(time=sub.indexes[cam.id][0].time)
        with pytest.raises(ValueError, match="unknown connection"):
            list(zerocopy.messages(reader, [cam]))
