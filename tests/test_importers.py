"""Importers: every format round-trips bit-exact; real fixtures are read or refused cleanly."""

import json
import math
import pickle
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.highlevel import AnyReader

from mts_eval.cli import main
from mts_eval.errors import MtsError, UntrustedPickleError
from mts_eval.geometry import get_geometry
from mts_eval.images import contiguous_rgb
from mts_eval.importers import expand_inputs, get_rig, open_trial, zerocopy
from mts_eval.importers.inspect import doctor, recording_info
from mts_eval.layout.manifest import write_manifest
from mts_eval.sim.recorder import FORMATS, write_trial
from tests.trials import authors_fields, make_trial

FIXTURES = Path(__file__).resolve().parents[2] / "shared" / "fixtures"
needs_fixtures = pytest.mark.skipif(not FIXTURES.exists(), reason="../shared/fixtures absent")
RIG = get_rig("harvey-2019")
GEOM = get_geometry("harvey-2019")
META = {"trial_id": "embedded-id", "method": "3dmts", "condition": {"theta": 45.0, "r": 0.048}}
SUFFIX = {
    "ros1": ".bag",
    "ros2-mcap": "",
    "ros2-sqlite3": "",
    "mcap": ".mcap",
    "mcap-ros1": ".mcap",
}


def write(tmp_path, fmt, trial, compressed=False, name="t"):
    return write_trial(
        tmp_path / f"{name}-{fmt}{SUFFIX[fmt]}", fmt, trial, RIG, GEOM, META, compressed
    )


@pytest.mark.parametrize("fmt", FORMATS)
def test_roundtrip_every_format(tmp_path, fmt):
    trial = make_trial(n_steps=3, depth=True)
    src = open_trial(write(tmp_path, fmt, trial), RIG)
    back = src.load()
    assert (back.trial_id, back.method, back.condition) == (
        "embedded-id",
        "3dmts",
        META["condition"],
    )
    assert len(back) == len(trial)
    for a, b in zip(trial.steps, back.steps, strict=True):
        assert a.t_ns == b.t_ns
        for i in range(9):
            assert b.image(i).t_ns == a.t_ns
            assert np.array_equal(a.image(i).rgb, b.image(i).rgb)
            assert np.array_equal(a.ground_truth.labels[i], b.ground_truth.labels[i])
        assert a.image(4).depth is not None and b.image(4).depth is None  # not read
        assert np.allclose(a.ee_pose, b.ee_pose, atol=1e-12)
        assert b.joint_names == a.joint_names
        assert np.array_equal(a.joint_positions, b.joint_positions)
        for field in ("pixel_sizes", "centre_x", "gradient", "pose_delta"):
            assert np.array_equal(getattr(a.logged, field), getattr(b.logged, field))
        assert b.logged.p_ref == a.logged.p_ref
    # the simulator stamps tf at each capture: the pose is the sample itself, not a blend
    assert src.report.sync.dropped == [0] * 18 and src.report.pose_method == {"exact"}


@pytest.mark.parametrize("degrees", [0, 90, 270])
def test_a_rig_of_any_rotation_records_what_it_reads_back(tmp_path, degrees):
    """The recorder turns images back by the rig's rotation, so that the importer's turn
    gives the scene's images again (wide images: a quarter turn swaps their axes)."""
    rig = replace(RIG, rotate=degrees)
    trial = make_trial(n_steps=2, size=(12, 8))
    path = write_trial(tmp_path / "t.bag", "ros1", trial, rig, GEOM, META)
    for a, b in zip(trial.steps, open_trial(path, rig).steps(), strict=True):
        for i in range(9):
            assert np.array_equal(a.image(i).rgb, b.image(i).rgb)
            assert np.array_equal(a.ground_truth.labels[i], b.ground_truth.labels[i])


def test_compressed_images_decode_close_and_keep_bytes(tmp_path):
    trial = make_trial(n_steps=2, size=(64, 48), labels=False)
    smooth = [np.clip(np.indices((48, 64)).sum(0)[..., None] * [2, 1, 3], 0, 255).astype(np.uint8)]
    steps = [
        s.__class__(
            s.index,
            s.t_ns,
            tuple(im.__class__(im.index, smooth[0], im.t_ns) for im in s.images),
            s.ee_pose,
        )
        for s in trial.steps
    ]
    trial = trial.__class__(trial.trial_id, "3dmts", tuple(steps))
    back = open_trial(write(tmp_path, "ros1", trial, compressed=True), RIG).load()
    img = back.steps[0].image(4)
    assert img.encoded is None  # harvey-2019 rotates, so the JPEG bytes are not what we show
    assert np.abs(img.rgb.astype(int) - smooth[0]).mean() < 3


def test_rotation_is_counter_clockwise_and_labels_and_formats_are_checked():
    """A rig's ``rotate`` turns images counter-clockwise; a label image may hold only the
    model's labels (0-3); a PNG CompressedImage keeps its format (Rerun is told which
    codec its bytes are in)."""
    from types import SimpleNamespace

    import cv2

    from mts_eval.importers.decode import compressed_rgb, label_image, rotate

    img = np.arange(6).reshape(2, 3)  # [[0 1 2] [3 4 5]]
    assert rotate(img, 90).tolist() == [[2, 5], [1, 4], [0, 3]]  # its right column on top
    assert rotate(img, 270).tolist() == [[3, 0], [4, 1], [5, 2]]
    assert rotate(img, 180).tolist() == [[5, 4, 3], [2, 1, 0]]
    mono = SimpleNamespace(encoding="mono8", height=2, width=3, step=3)
    labels = np.uint8([0, 1, 2, 3, 0, 1])
    assert label_image(SimpleNamespace(**vars(mono), data=labels), "x").tolist() == [
        [0, 1, 2],
        [3, 0, 1],
    ]
    with pytest.raises(MtsError, match="label image holds 4"):
        label_image(SimpleNamespace(**vars(mono), data=np.full(6, 4, np.uint8)), "x")
    colour = np.indices((8, 8)).sum(0).astype(np.uint8)[..., None] * np.uint8([9, 3, 1])
    for ext, fmt in ((".png", "png"), (".jpg", "jpeg")):
        data = np.frombuffer(cv2.imencode(ext, colour)[1].tobytes(), np.uint8)
        msg = SimpleNamespace(format=f"rgb8; {fmt} compressed bgr8", data=data)
        assert compressed_rgb(msg, "x")[2] == fmt


def test_each_camera_reads_its_first_topic_present_and_none_shares_one():
    """Where no one pattern carries every camera, each camera reads its first candidate
    present (raw before compressed, as the rig lists them); two cameras on one topic are
    named."""
    from mts_eval.layout.rig import RigProfile

    raw, jpeg = RIG.camera_topics[:2]
    topics = {raw.format(i=i) for i in range(9) if i != 5} | {jpeg.format(i=i) for i in (3, 5)}
    chosen, missing = RIG.find_cameras(topics)
    assert missing == [] and chosen[3] == raw.format(i=3) and chosen[5] == jpeg.format(i=5)
    assert RigProfile.shared_topics({0: "/a", 1: "/b", 2: "/b"}) == (
        "cameras [1, 2] all read /b (a camera_topics entry without {i})"
    )
    assert RigProfile.shared_topics({0: "/a", 1: "/b"}) is None


def test_same_input_gives_byte_identical_files(tmp_path):
    trial = make_trial(n_steps=2)
    for fmt in ("ros1", "mcap"):
        a = write(tmp_path, fmt, trial, name="a").read_bytes()
        b = write(tmp_path, fmt, trial, name="b").read_bytes()
        assert a == b


def test_streaming_holds_a_few_captures(tmp_path):
    trial = make_trial(n_steps=40, size=(224, 224), labels=False)
    path = write(tmp_path, "ros1", trial)
    del trial
    src = open_trial(path, RIG)
    tracemalloc.start()
    n = sum(1 for _ in src.steps())
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    whole = 40 * 9 * 224 * 224 * 3
    assert n == 40 and peak < whole / 5, f"peak {peak / 1e6:.1f} MB for {whole / 1e6:.1f} MB"


def test_raw_colour_images_are_views_of_the_buffer(tmp_path):
    from mts_eval.importers.decode import raw_rgb
    from mts_eval.importers.fastmsg import Header, ImageMsg, Stamp

    rgb = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    buf = np.zeros((4, 20), np.uint8)  # rows padded: step 20 > 18
    buf[:, :18] = rgb.reshape(4, 18)

    def msg(enc, data=buf, step=20):
        return ImageMsg(Header(Stamp(0, 0), ""), 4, 6, enc, 0, step, data.reshape(-1))

    view = raw_rgb(msg("rgb8"), (), "x")
    assert np.array_equal(view, rgb) and np.shares_memory(view, buf)
    bgr = raw_rgb(msg("bgr8"), (), "x", 180)
    assert np.array_equal(bgr, rgb[::-1, ::-1, ::-1]) and np.shares_memory(bgr, buf)
    assert np.array_equal(contiguous_rgb(bgr), bgr)  # padded rows: numpy's copy
    tight = rgb.reshape(-1).copy()
    bgr = raw_rgb(msg("8UC3", tight, 18), ("8UC3",), "x", 180)
    assert np.shares_memory(bgr, tight)
    out = contiguous_rgb(bgr)  # one OpenCV pass
    assert out.flags.c_contiguous and np.array_equal(out, rgb[::-1, ::-1, ::-1])


def test_manifest_overrides_embedded_metadata(tmp_path):
    path = write(tmp_path, "mcap", make_trial(n_steps=1))
    write_manifest(
        tmp_path / "manifest.toml",
        {"name": "x", "rig": "harvey-2019"},
        [
            {
                "recording": path.name,
                "trial_id": "m1",
                "method": "naive",
                "condition": {"theta": -45.0},
            }
        ],
    )
    (inp,) = expand_inputs([str(tmp_path)])
    src = open_trial(inp.path, RIG, inp.overrides)
    assert (src.trial_id, src.method, src.condition["theta"], src.condition["r"]) == (
        "m1",
        "naive",
        -45.0,
        0.048,
    )


def _break(tmp_path, mutate):
    trial = make_trial(n_steps=2, labels=False)
    return write_trial(tmp_path / "bad.bag", "ros1", mutate(trial), RIG, GEOM, META)


def test_nan_pose_is_one_clear_error(tmp_path):
    def nan_pose(trial):
        s = trial.steps[1]
        pose = np.array(s.ee_pose)
        object.__setattr__(s, "ee_pose", np.where(np.eye(4) > 0, np.nan, pose))
        return trial

    path = _break(tmp_path, nan_pose)
    with pytest.raises(
        MtsError,
        match=r"bad\.bag: capture at t=\d+\.\d+ s: /tf: pose "
        r"harvey_base_link -> pi_camera_link contains NaN",
    ):
        open_trial(path, RIG).load()


def test_missing_camera_is_one_clear_error(tmp_path):
    def drop_cam(trial):
        steps = tuple(s.__class__(s.index, s.t_ns, s.images[:8], s.ee_pose) for s in trial.steps)
        return trial.__class__(trial.trial_id, "3dmts", steps)

    path = _break(tmp_path, drop_cam)
    with pytest.raises(MtsError, match=r"camera\(s\) \[8\] missing: no /pi_camera_8/rgb_image"):
        open_trial(path, RIG).load()
    res = CliRunner().invoke(main, ["doctor", str(path)])
    assert res.exit_code == 1 and "FAIL cameras: 8 of 9" in res.output


def test_truncated_and_corrupt_files(tmp_path):
    path = write(tmp_path, "ros1", make_trial(n_steps=3, labels=False))
    data = path.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100)
    runner = CliRunner()
    for bad in (cut, junk):
        for cmd in (["info", str(bad)], ["doctor", str(bad)]):
            res = runner.invoke(main, cmd)
            assert res.exit_code != 0
            assert "Traceback" not in res.output and str(bad) in res.output


def test_a_bag_without_its_index_says_why(tmp_path):
    """A ROS 1 bag whose index was never written (rosbag record stopped before it closed
    the file: its header's index_pos is 0) or lies past the end (a copy cut short) is one
    line that says which, and how to recover it."""
    path = write(tmp_path, "ros1", make_trial(n_steps=3, labels=False))
    data = bytearray(path.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    index_pos = int.from_bytes(data[at : at + 8], "little")
    unindexed = tmp_path / "unindexed.bag"
    unindexed.write_bytes(bytes(data[:at]) + bytes(8) + bytes(data[at + 8 :]))
    cut, at_index = tmp_path / "cut.bag", tmp_path / "at_index.bag"
    cut.write_bytes(bytes(data[: index_pos - 100]))
    at_index.write_bytes(bytes(data[:index_pos]))  # cut where the index begins
    gone = "without the index that begins at byte"
    for bad, said in (
        (unindexed, "it has no index: its rosbag record was stopped before it closed the file"),
        (cut, f"it ends at byte {index_pos - 100}, {gone} {index_pos}"),
        (at_index, f"it ends at byte {index_pos}, {gone} {index_pos}"),
    ):
        res = CliRunner().invoke(main, ["replay", str(bad), "--out", str(tmp_path / "o")])
        assert res.exit_code == 2 and said in res.output and "rosbag reindex" in res.output
    # a header that names no index position is not said to have none
    no_field = tmp_path / "no_field.bag"
    op_only = (8).to_bytes(4, "little") + (4).to_bytes(4, "little") + b"op=\x03"
    no_field.write_bytes(zerocopy.ROS1_MAGIC + op_only + bytes(64))
    assert zerocopy.ros1_index_gap(no_field) is None


def test_custom_rig_hits_malformed_images(tmp_path):
    if not FIXTURES.exists():
        pytest.skip("../shared/fixtures absent")
    bag = FIXTURES / "ros2" / "all_types_malformed_mcap"
    for topic, message in [
        ("/test/sensor_msgs/image", "does not match height x step"),
        ("/test/sensor_msgs/compressed_image", "is not a decodable image"),
    ]:
        rig_file = tmp_path / "mal.toml"
        rig_file.write_text(
            f'name = "mal"\ngeometry = "harvey-2019"\nn_cameras = 9\n'
            f'camera_topics = ["{topic}"]\n[pose]\nsource = "tf"\n'
            'parent = "a"\nchild = "b"\n'
        )
        checks = doctor(bag, get_rig(str(rig_file)))
        images = next(c for c in checks if c.name == "images")
        assert images.status == "FAIL" and message in images.detail and topic in images.detail


@needs_fixtures
def test_mono_camera_images_are_refused(tmp_path):
    """A mono8 camera was expanded to grey RGB, where every colour segmenter scores p = 0
    without a word; now doctor and replay name the topic and the encoding."""
    rig_file = tmp_path / "dvs.toml"
    rig_file.write_text(
        'name = "dvs"\ngeometry = "harvey-2019"\nn_cameras = 9\n'
        'camera_topics = ["/dvs/image_raw"]\n[pose]\nsource = "tf"\nparent = "a"\nchild = "b"\n'
    )
    bag = FIXTURES / "ros1" / "tiny_images.bag"
    # with the default rig: its two image topics, not "1 Image topics /dvs{i}/image_raw"
    cameras = {c.name: c for c in doctor(bag, RIG)}["cameras"].detail
    assert cameras.endswith("image topics here: /dvs/image_raw, /dvs1/image_raw")
    checks = doctor(bag, get_rig(str(rig_file)))
    images = next(c for c in checks if c.name == "images")
    assert images.status == "FAIL" and "/dvs/image_raw" in images.detail
    assert "encoding mono8 is grey" in images.detail
    # the rig's one topic for nine cameras is named too (it read one camera's images as all)
    cameras = next(c for c in checks if c.name == "cameras")
    assert (
        cameras.status == "FAIL"
        and "cameras [0, 1, 2, 3, 4, 5, 6, 7, 8] all read" in cameras.detail
    )
    res = CliRunner().invoke(
        main,
        [
            "replay",
            str(FIXTURES / "ros1" / "tiny_images.bag"),
            *("--rig", str(rig_file), "--out", str(tmp_path / "r")),
        ],
    )
    assert res.exit_code != 0 and "all read /dvs/image_raw" in res.output


@needs_fixtures
@pytest.mark.parametrize(
    "rel",
    [
        "ros1/tiny_images.bag",
        "ros1/tf_example.bag",
        "ros1/turtlesim-lz4.bag",
        "ros1/no-messages.bag",
        "ros2/tf_example",
        "ros2/nav2_turtlebot.mcap",
        "ros2/talker_mcap",
        "ros2/all_types_malformed_mcap",
    ],
)
def test_fixture_info_counts_match_rosbags_and_doctor_explains(rel):
    path = FIXTURES / rel
    with AnyReader([path]) as reader:
        expected = {}
        for c in reader.connections:
            expected[c.topic] = expected.get(c.topic, 0) + c.msgcount
    info = recording_info(path)
    assert {t["topic"]: t["count"] for t in info["topics"]} == expected
    checks = doctor(path, RIG)
    assert any(c.status == "FAIL" for c in checks)
    reasons = " ".join(c.detail for c in checks if c.status == "FAIL")
    assert "not a camera-array trial" in reasons or "no messages" in reasons


@needs_fixtures
def test_fixture_details():
    info = recording_info(FIXTURES / "ros1" / "turtlesim-lz4.bag")
    assert info["compression"] == "lz4" and info["container"] == "ros1 bag"
    assert recording_info(FIXTURES / "ros2" / "tf_example")["storage"] == "sqlite3"
    tf = {t["topic"]: t for t in recording_info(FIXTURES / "ros1" / "tf_example.bag")["topics"]}
    assert tf["/tf"]["count"] == 517 and tf["/tf"]["rate_hz"] > 1
    res = CliRunner().invoke(main, ["info", str(FIXTURES / "ros1" / "empty-file.bag")])
    assert res.exit_code == 2
    assert res.output.strip().endswith("empty-file.bag: file is empty (0 bytes)")
    res = CliRunner().invoke(main, ["doctor", "--json", str(FIXTURES / "ros1" / "tf_example.bag")])
    doc = json.loads(res.output.split("\n1 of 1")[0])
    pose = next(c for c in next(iter(doc.values())) if c["name"] == "pose")
    assert pose["status"] == "FAIL" and "harvey_base_link -> pi_camera_link" in pose["detail"]


@needs_fixtures
def test_doctor_says_which_mcap_chunks_cannot_be_verified():
    """nav2_turtlebot.mcap's chunk was written without a CRC: before, doctor implied every
    MCAP read is verified; talker's chunk has one (and is verified)."""
    rig = get_rig("harvey-2019")

    def integrity(rel):
        return [c.detail for c in doctor(FIXTURES / "ros2" / rel, rig) if c.name == "integrity"]

    assert integrity("nav2_turtlebot.mcap") == [
        "1 of 1 MCAP chunk(s) carry no CRC (the writer computed none): corrupted bytes in "
        "them cannot be detected"
    ]
    assert integrity("talker_mcap") == [] and integrity("talker_mcap/talker.mcap") == []
    assert "stores no checksums" in integrity("tf_example")[0]


def test_doctor_passes_on_written_trials(tmp_path):
    for fmt in FORMATS:
        checks = doctor(write(tmp_path, fmt, make_trial(n_steps=3)), RIG)
        assert [c.status for c in checks if c.status not in ("PASS", "INFO")] == [], checks
        no_checksums = [c for c in checks if c.name == "integrity"]
        assert bool(no_checksums) == (fmt in ("ros1", "ros2-sqlite3")), (fmt, checks)


def test_doctor_checks_a_dataset_with_its_manifests_rig(tmp_path):
    """doctor takes a dataset folder like every command (each recording it lists) and
    checks each against the rig its manifest names; before, the folder was 'not a
    recording' and the manifest's rig was ignored for harvey-2019. --rig still wins."""
    from importlib import resources

    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    (tmp_path / "other.toml").write_text(text.replace('name = "harvey-2019"', 'name = "other"'))
    bag = write(tmp_path, "ros1", make_trial(n_steps=3))
    entries = [{"recording": bag.name, "trial_id": "a"}]
    write_manifest(tmp_path / "manifest.toml", {"rig": "other.toml"}, entries)
    res = CliRunner().invoke(main, ["doctor", str(tmp_path)])
    assert res.exit_code == 0 and f"{bag} (rig other):" in res.output, res.output
    res = CliRunner().invoke(main, ["doctor", str(tmp_path), "--rig", "harvey-2019"])
    assert res.exit_code == 0 and f"{bag} (rig harvey-2019):" in res.output, res.output
    # replay with --rig: before, run.json named the manifest's rig for each trial although
    # another was used, and nothing said the manifest's rig was replaced
    out = tmp_path.with_name(f"{tmp_path.name}-replay")  # outside the dataset
    args = ["replay", str(tmp_path), "--segmenter", "logged", "--out", str(out)]
    res = CliRunner().invoke(main, [*args, "--rig", "harvey-2019"])
    assert res.exit_code == 0, res.output
    assert (
        "warning: --rig harvey-2019 replaces rig other, which the manifest names for 1 "
        in res.output
    )
    doc = json.loads((out / "run.json").read_text())
    assert [d["rig"] for d in doc["trial_inputs"]] == ["harvey-2019"]
    assert [w for w in doc["warnings"] if "replaces rig" in w] == [
        "--rig harvey-2019 replaces rig other, which the manifest names for 1 trial(s)"
    ]  # recorded as well as said
    res = CliRunner().invoke(main, [*args, "--force"])
    assert res.exit_code == 0 and "replaces rig" not in res.output
    sweep = ["sweep", str(tmp_path), "--segmenter", "logged", "--grid", "w1=1,0.8"]
    res = CliRunner().invoke(main, [*sweep, "--rig", "harvey-2019", "--out", f"{out}-sweep"])
    assert res.exit_code == 0, res.output
    warned = json.loads(Path(f"{out}-sweep", "run.json").read_text())["warnings"]
    assert any("replaces rig other" in w for w in warned)


def test_segment_fit_reads_a_dataset_with_its_manifests_rig(tmp_path):
    """segment fit / eval read each trial with its manifest's rig (here one whose camera
    topics the recording lacks: the error names it); before, --rig's default harvey-2019
    replaced it silently. --rig still wins."""
    from importlib import resources

    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    text = text.replace('name = "harvey-2019"', 'name = "other"').replace("/pi_camera_", "/cam_")
    (tmp_path / "other.toml").write_text(text)
    bag = write(tmp_path, "ros1", make_trial(n_steps=2))
    write_manifest(tmp_path / "manifest.toml", {"rig": "other.toml"}, [{"recording": bag.name}])
    args = ["segment", "fit", str(tmp_path), "--out", str(tmp_path / "m.toml")]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2 and "rig other" in res.output, res.output
    res = CliRunner().invoke(main, [*args, "--rig", "harvey-2019"])
    assert res.exit_code == 0 and "fitted on" in res.output, res.output


def test_cli_rig_list_show_and_info(tmp_path):
    runner = CliRunner()
    assert "harvey-2019" in runner.invoke(main, ["rig", "list"]).output
    doc = json.loads(runner.invoke(main, ["rig", "show", "harvey-2019", "--json"]).output)
    assert doc["rotate"] == 180 and doc["pose"]["child"] == "pi_camera_link"
    path = write(tmp_path, "ros2-sqlite3", make_trial(n_steps=3))
    res = runner.invoke(main, ["info", "--json", str(path)])
    (info,) = json.loads(res.output)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/pi_camera_3/rgb_image"]["count"] == 3
    assert topics["/pi_camera_3/rgb_image"]["rate_hz"] == pytest.approx(20.0)
    assert info["storage"] == "sqlite3" and info["metadata"]["trial_id"] == "embedded-id"


def test_authors_mat_and_pickle(tmp_path):
    from scipy.io import savemat

    trial = make_trial(n_steps=3, labels=False)
    fields = authors_fields(trial)
    savemat(tmp_path / "trial.mat", fields)
    back = open_trial(tmp_path / "trial.mat", RIG).load()
    assert len(back) == 4  # 3 measured steps + the end image
    assert np.array_equal(back.steps[1].image(7).rgb, trial.steps[1].image(7).rgb)
    assert back.steps[2].logged.p_ref == pytest.approx(0.2)
    assert back.condition["w2"] == pytest.approx(0.2) and back.condition["occlusion_angle"] == 45
    with (tmp_path / "trial.pickle").open("wb") as fh:
        pickle.dump(fields, fh, protocol=2)
    with pytest.raises(UntrustedPickleError, match="read only if trusted"):
        open_trial(tmp_path / "trial.pickle", RIG)
    back = open_trial(tmp_path / "trial.pickle", RIG, trust_pickle=True).load()
    assert np.array_equal(back.steps[0].image(0).rgb, trial.steps[0].image(0).rgb)
    # the end image has no logged p: segmenter 'logged' cannot score the trial, and says why
    res = CliRunner().invoke(
        main,
        [
            "replay",
            str(tmp_path / "trial.mat"),
            "--segmenter",
            "logged",
            "--out",
            str(tmp_path / "x"),
        ],
    )
    assert res.exit_code == 2
    assert "step 3: no logged pixel sizes for 9 cameras (segmenter 'logged'); it has 1 " in (
        res.output
    )


def test_an_authors_file_gives_each_step_its_own_row(tmp_path):
    """Poses as the file's conventions say (xyz + quaternion x, y, z, w; xyz + Euler
    angles as Rx(a) Ry(b) Rz(c), V-REP's), each step its own gradient, the end image at
    the pose after the last move where the file has one, and a naive file by its name in
    any case."""
    from scipy.io import savemat
    from scipy.spatial.transform import Rotation

    trial = make_trial(n_steps=3, labels=False)
    fields = authors_fields(trial)
    rng = np.random.default_rng(4)
    quats = Rotation.random(4, random_state=5).as_quat()  # x, y, z, w
    euler = rng.uniform(-1.2, 1.2, (4, 3))
    fields["gradient"] = rng.normal(size=(3, 3))
    for name, rows, want in (
        ("quat", quats, Rotation.from_quat(quats).as_matrix()),
        ("euler", euler, Rotation.from_euler("XYZ", euler).as_matrix()),  # intrinsic x-y-z
    ):
        xyz = rng.uniform(-1, 1, (4, 3))
        savemat(tmp_path / f"{name}.mat", {**fields, "ee_pose": np.c_[xyz, rows]})
        steps = open_trial(tmp_path / f"{name}.mat", RIG).load().steps
        assert len(steps) == 4  # three measured, then the end image after the last move
        for k, step in enumerate(steps):
            assert np.allclose(step.ee_pose[:3, :3], want[k], atol=1e-12)
            assert np.allclose(step.ee_pose[:3, 3], xyz[k], atol=1e-12)
        for k in range(3):
            assert np.allclose(steps[k].logged.gradient, fields["gradient"][k])
    savemat(tmp_path / "Trial_NAIVE_1.mat", fields)
    assert open_trial(tmp_path / "Trial_NAIVE_1.mat", RIG).method == "naive"


@pytest.mark.parametrize(
    "command",
    [["replay", "--out"], ["sweep", "--grid", "w1=1,0.5", "--out"], ["view", "--save"]],
)
def test_every_command_that_reads_trials_takes_trust_pickle(tmp_path, command):
    """sweep and view refused a .pickle although --trust-pickle was given."""
    with (tmp_path / "trial.pickle").open("wb") as fh:
        pickle.dump(authors_fields(make_trial(n_steps=3, labels=False)), fh, protocol=2)
    args = [command[0], str(tmp_path / "trial.pickle"), *command[1:]]
    res = CliRunner().invoke(main, [*args, str(tmp_path / "a")])
    assert res.exit_code == 2 and "--trust-pickle" in res.output and not (tmp_path / "a").exists()
    res = CliRunner().invoke(main, [*args, str(tmp_path / "b"), "--trust-pickle"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "b").is_dir()


def test_logged_steps_mode_keeps_only_logged_captures(tmp_path):
    trial = make_trial(n_steps=4, labels=False)
    steps = tuple(
        s
        if s.index % 2 == 0
        else s.__class__(s.index, s.t_ns, s.images, s.ee_pose, s.joint_names, s.joint_positions)
        for s in trial.steps
    )
    path = write_trial(
        tmp_path / "t.bag", "ros1", trial.__class__("t", "3dmts", steps), RIG, GEOM, META
    )
    rig_file = tmp_path / "logged.toml"
    text = Path(RIG.source_file).read_text().replace('steps = "captures"', 'steps = "logged"')
    rig_file.write_text(text.replace('name = "harvey-2019"', 'name = "logged"'))
    back = open_trial(path, get_rig(str(rig_file))).load()
    assert [s.t_ns for s in back.steps] == [trial.steps[0].t_ns, trial.steps[2].t_ns]
    assert all(s.logged is not None for s in back.steps)


def test_pose_from_a_posestamped_topic(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    T = store.types
    path = tmp_path / "pose.bag"
    img = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    with Writer(path) as w:
        conns = {
            i: w.add_connection(f"/cam{i}/image", "sensor_msgs/msg/Image", typestore=store)
            for i in range(9)
        }
        pose_conn = w.add_connection("/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        for k in range(3):
            t = 10**18 + k * 10**8
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            hdr = T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="base")
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.1 * k, y=0.0, z=1.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            )
            msg = T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose)
            w.write(pose_conn, t, store.serialize_ros1(msg, "geometry_msgs/msg/PoseStamped"))
            for i in range(9):
                im = T["sensor_msgs/msg/Image"](
                    header=hdr,
                    height=4,
                    width=5,
                    encoding="rgb8",
                    is_bigendian=0,
                    step=15,
                    data=img.reshape(-1),
                )
                w.write(conns[i], t, store.serialize_ros1(im, "sensor_msgs/msg/Image"))
    rig_file = tmp_path / "pose.toml"
    rig_file.write_text(
        'name = "pose"\ngeometry = "harvey-2019"\nn_cameras = 9\n'
        'camera_topics = ["/cam{i}/image"]\n'
        '[pose]\nsource = "topic"\ntopic = "/ee_pose"\n'
    )
    back = open_trial(path, get_rig(str(rig_file))).load()
    assert [s.ee_pose[0, 3] for s in back.steps] == pytest.approx([0.0, 0.1, 0.2])
    assert np.array_equal(back.steps[1].image(3).rgb, img)


@settings(max_examples=80, deadline=None)
@given(
    h=st.integers(0, 7),
    w=st.integers(0, 7),
    extra=st.integers(0, 5),
    enc=st.sampled_from(["rgb8", "8UC3", "mono8", "bgr8", "x"]),
    frame=st.text(max_size=6),
    sec=st.integers(0, 2**31 - 1),
    nsec=st.integers(0, 999_999_999),
    ros1=st.booleans(),
    seed=st.integers(0, 99),
)
def test_fast_image_parser_equals_rosbags(h, w, extra, enc, frame, sec, nsec, ros1, seed):
    from rosbags.typesys import Stores, get_typestore

    from mts_eval.importers.fastmsg import parse_image

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    hdr = (
        T["std_msgs/msg/Header"](seq=3, stamp=stamp, frame_id=frame)
        if ros1
        else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
    )
    data = np.random.default_rng(seed).integers(0, 256, h * (w + extra), dtype=np.uint8)
    msg = T["sensor_msgs/msg/Image"](
        header=hdr,
        height=h,
        width=w,
        encoding=enc,
        is_bigendian=seed % 2,
        step=w + extra,
        data=data,
    )
    typ = "sensor_msgs/msg/Image"
    raw = store.serialize_ros1(msg, typ) if ros1 else store.serialize_cdr(msg, typ)
    ref = store.deserialize_ros1(raw, typ) if ros1 else store.deserialize_cdr(raw, typ)
    got = parse_image(raw, cdr=not ros1)
    assert (got.header.stamp.sec, got.header.stamp.nanosec, got.header.frame_id) == (
        ref.header.stamp.sec,
        ref.header.stamp.nanosec,
        ref.header.frame_id,
    )
    assert (got.height, got.width, got.encoding, got.is_bigendian, got.step) == (
        ref.height,
        ref.width,
        ref.encoding,
        ref.is_bigendian,
        ref.step,
    )
    assert np.array_equal(got.data, ref.data)
    assert parse_image(raw[: len(raw) // 2], cdr=not ros1) is None or len(raw) < 40
    # bytes beyond the message (and CDR's padding) are another layout: rosbags reads it
    assert parse_image(bytes(raw) + bytes(1 if ros1 else 4), cdr=not ros1) is None


@settings(max_examples=40, deadline=None)
@given(
    frames=st.lists(st.text(min_size=0, max_size=9), min_size=0, max_size=3),
    text=st.text(max_size=40),
    values=st.lists(st.floats(allow_nan=False, width=64), min_size=7, max_size=7),
    n_joints=st.integers(0, 7),
    sec=st.integers(0, 2**31 - 1),
    ros1=st.booleans(),
)
def test_fast_tf_joint_state_and_string_parsers_equal_rosbags(
    frames, text, values, n_joints, sec, ros1
):
    from mts_eval.importers.fastmsg import fast_parse
    from mts_eval.sim.recorder import _store

    store = _store(ros1, RIG)
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=sec % 10**9)

    def header(frame):
        extra = {"seq": 7} if ros1 else {}
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    x, y, z, qx, qy, qz, qw = values
    tf = T["tf2_msgs/msg/TFMessage"](
        transforms=[
            T["geometry_msgs/msg/TransformStamped"](
                header=header(f),
                child_frame_id=f + "_child",
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
            for f in frames
        ]
    )
    q = np.array(values[:n_joints])
    js = T["sensor_msgs/msg/JointState"](
        header=header("base"),
        name=[f"j{i}" for i in range(n_joints)],
        position=q,
        velocity=q[::-1].copy(),
        effort=np.zeros(0),
    )
    string = T["std_msgs/msg/String"](data=text)
    for msg, typ in (
        (tf, "tf2_msgs/msg/TFMessage"),
        (js, "sensor_msgs/msg/JointState"),
        (string, "std_msgs/msg/String"),
    ):
        raw = store.serialize_ros1(msg, typ) if ros1 else store.serialize_cdr(msg, typ)
        ref = store.deserialize_ros1(raw, typ) if ros1 else store.deserialize_cdr(raw, typ)
        got = fast_parse(typ, raw, cdr=not ros1)
        assert got is not None and fast_parse(typ, raw[:-1], cdr=not ros1) is None
        assert fast_parse(typ, bytes(raw) + bytes(1 if ros1 else 4), cdr=not ros1) is None
        if typ.startswith("tf2"):
            assert len(got.transforms) == len(ref.transforms)
            for g, r in zip(got.transforms, ref.transforms, strict=True):
                assert (g.header.stamp.sec, g.header.frame_id, g.child_frame_id) == (
                    r.header.stamp.sec,
                    r.header.frame_id,
                    r.child_frame_id,
                )
                for part in ("translation", "rotation"):
                    a, b = getattr(g.transform, part), getattr(r.transform, part)
                    assert all(getattr(a, k) == getattr(b, k) for k in a._fields)
        elif typ.endswith("String"):
            assert got.data == ref.data
        else:
            assert got.name == list(ref.name) and got.header.stamp.sec == sec
            for k in ("position", "velocity", "effort"):
                assert np.array_equal(getattr(got, k), getattr(ref, k))


IMAGE_FIELDS = "string encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data"


def image_store(definition, more=()):
    """A ROS 1 typestore whose sensor_msgs/Image has ``definition`` (and the ``more``
    (text, name) definitions), and a 2 x 3 rgb8 image of it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    header = "uint32 seq\ntime stamp\nstring frame_id"
    types = dict(get_types_from_msg(header, "std_msgs/msg/Header"))
    types.update(get_types_from_msg(definition, "sensor_msgs/msg/Image"))
    for text, name in more:
        types.update(get_types_from_msg(text, name))
    store.register(types)
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    msg = T["sensor_msgs/msg/Image"](
        header=T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="c"),
        height=2,
        width=3,
        encoding="rgb8",
        is_bigendian=0,
        step=9,
        data=np.arange(18, dtype=np.uint8),
    )
    return store, msg


def _one_image_bag(path, definition, extra=b""):
    """A ROS 1 bag of one 2 x 3 rgb8 image whose sensor_msgs/Image has ``definition``."""
    from rosbags.rosbag1 import Writer

    store, msg = image_store(definition)
    with Writer(path) as w:
        conn = w.add_connection("/cam", "sensor_msgs/msg/Image", typestore=store)
        w.write(
            conn, 1_000_000_000, bytes(store.serialize_ros1(msg, "sensor_msgs/msg/Image")) + extra
        )
    return path


def test_a_type_defined_otherwise_than_the_standard_is_read_by_its_definition(tmp_path):
    """The direct parsers read a type's standard layout whatever the recording defined: an
    Image whose definition lists width before height was read 3 x 2 instead of 2 x 3. Now
    only a standard definition (by its MD5 sum) is parsed directly; the standard one is
    not even parsed at opening, and a message of it that the direct parser refuses is read
    by rosbags, with its definition parsed then."""
    from mts_eval.importers.fastmsg import ImageMsg
    from mts_eval.importers.open import open_recording

    fields = f"std_msgs/Header header\nuint32 {{}}\nuint32 {{}}\n{IMAGE_FIELDS}"
    swapped = _one_image_bag(tmp_path / "swapped.bag", fields.format("width", "height"))
    (m,) = open_recording(swapped).messages({"/cam"})
    assert not isinstance(m.msg, ImageMsg) and (m.msg.height, m.msg.width) == (2, 3)
    standard = _one_image_bag(tmp_path / "standard.bag", fields.format("height", "width"))
    (m,) = open_recording(standard).messages({"/cam"})
    assert isinstance(m.msg, ImageMsg) and (m.msg.height, m.msg.width) == (2, 3)
    longer = _one_image_bag(tmp_path / "l.bag", fields.format("height", "width"), b"\0")
    with pytest.raises(MtsError, match=r"l\.bag: /cam at log time 1\.000 s: .* size mismatch"):
        list(open_recording(longer).messages({"/cam"}))


def test_sqlite3_bag_without_definitions_falls_back_to_the_rigs_msg_files(tmp_path, monkeypatch):
    import sqlite3

    import mts_eval.importers.build as build

    trial = make_trial(n_steps=2, labels=False)
    path = write(tmp_path, "ros2-sqlite3", trial)
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:  # as an older ROS 2 bag: no embedded definitions
        con.execute("DELETE FROM message_definitions")
    back = open_trial(path, RIG).load()
    assert np.array_equal(back.steps[1].logged.pixel_sizes, trial.steps[1].logged.pixel_sizes)
    monkeypatch.setattr(build, "msg_texts", lambda rig: {})  # without the rig's .msg files
    with pytest.raises(MtsError, match="move_to_see_data"):
        open_trial(path, RIG).load()


def _vrep_fields(n, start_rgb, end_rgb, p_last=0.45):
    """A trial file in the authors' V-REP field layout (authors-experiment.md)."""
    return {
        "count": n,
        "gradient": np.tile([0.0, 0.0, 20.0], (n, 1)),
        "ref_pixel_size": np.r_[np.linspace(0.05, 0.2, n - 1), p_last],
        "ref_pixel_size_no_noise": 0.1,
        "ref_manip": np.full(n, 0.2),
        "ee_pose": np.array([[0.3, 0.6, 0.6 + 0.01 * k, 0.0, 0.0, 0.0] for k in range(n)]),
        "pose_deltas": np.zeros((n, 6)),
        "start_end_images": np.stack([start_rgb[..., ::-1], end_rgb[..., ::-1]]),
        "capsicum_position": [0.4, 0.6, 0.7],
        "occlusion_position": [0.3, 0.65, 0.7],
        "occlusion_angle": 0.7853981633974483,
        "radius": 0.06,
        "weights": [1.0, 0.0],
    }


def test_authors_vrep_files_replay_from_their_two_images(tmp_path):
    """V-REP trial files keep only start and end images: dA comes from them, the steps
    from the logged values, and nothing reads as zero silently."""
    from scipy.io import savemat

    from mts_eval.segment import get_segmenter
    from tests.synthetic import pepper_image

    start, end = pepper_image(2)[0], pepper_image(1)[0]
    savemat(tmp_path / "vrep_sim_trial_0.mat", _vrep_fields(5, start, end))
    savemat(tmp_path / "vrep_sim_naive_trial_0.mat", _vrep_fields(2, start, end, 0.2))
    seg = get_segmenter("rotated-hsv-gaussian")
    p0, pn = seg.segment(start).p, seg.segment(end).p
    assert pn - p0 > 0.02
    res = CliRunner().invoke(
        main,
        [
            "replay",
            str(tmp_path / "vrep_sim_trial_0.mat"),
            str(tmp_path / "vrep_sim_naive_trial_0.mat"),
            "--out",
            str(tmp_path / "rp"),
        ],
    )
    assert res.exit_code == 0, res.output
    import pandas as pd

    t = pd.read_csv(tmp_path / "rp" / "trials.csv").set_index("trial")
    mts, naive = t.loc["vrep_sim_trial_0"], t.loc["vrep_sim_naive_trial_0"]
    for row in (mts, naive):
        assert row["delta_area_pct"] == pytest.approx(100 * (pn - p0))
        assert not row["censored"]
    # p_max at the last logged step (4), then the authors' final move: the end image
    assert (mts["method"], mts["steps"], mts["stop_reason"]) == ("3dmts", 5, "p_max")
    assert "V-REP layout" in mts["notes"] and "gradient as logged at 5 of them" in mts["notes"]
    assert (naive["method"], naive["steps"]) == ("naive", 1)
    assert "assumed from the file name" in naive["notes"]
    # a naive file with more than its two entries is refused in one line
    savemat(tmp_path / "bad_naive.mat", _vrep_fields(3, start, end))
    with pytest.raises(MtsError, match="naive file holds 2 entries"):
        open_trial(tmp_path / "bad_naive.mat", RIG, {"method": "naive"}).load()


def test_a_manifests_own_rig_is_honoured(tmp_path):
    """rig = "custom.toml" in a manifest is used when --rig is not given (it was ignored)."""
    from importlib import resources

    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    text = text.replace('name = "harvey-2019"', 'name = "custom"').replace(
        '["/pi_camera_{i}/rgb_image", "/pi_camera_{i}/image_raw/compressed"]', '["/cam{i}/image"]'
    )
    (tmp_path / "custom.toml").write_text(text)
    custom = get_rig(str(tmp_path / "custom.toml"))
    write_trial(tmp_path / "t.bag", "ros1", make_trial(n_steps=2), custom, GEOM, META)
    write_manifest(
        tmp_path / "manifest.toml",
        {"name": "mine", "rig": "custom.toml"},
        [{"recording": "t.bag", "trial_id": "t", "method": "3dmts"}],
    )
    manifest = str(tmp_path / "manifest.toml")
    res = CliRunner().invoke(
        main, ["replay", manifest, "--segmenter", "logged", "--out", str(tmp_path / "a")]
    )
    assert res.exit_code == 0, res.output
    args = ["replay", manifest, "--segmenter", "logged", "--rig", "harvey-2019"]
    res = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "b")])
    assert res.exit_code != 0 and "camera(s) [0, 1, 2, 3, 4, 5, 6, 7, 8] missing" in res.output


def test_a_dropped_capture_is_said_and_strict_refuses_it(tmp_path):
    """A capture with one camera's image missing is dropped by the synchroniser: replay
    says so in one warning line, counts it in trials.csv and names it in the notes."""
    from dataclasses import replace

    trial = make_trial(n_steps=4)
    s = trial.steps[2]
    gap = replace(s, images=tuple(im for im in s.images if im.index != 3))
    trial = replace(trial, steps=(*trial.steps[:2], gap, trial.steps[3]))
    path = write(tmp_path, "ros1", trial)
    res, row = _replay_logged(path, tmp_path / "a")
    assert "1 capture(s) dropped" in res.output
    assert row["dropped_captures"] == 1 and row["recorded_steps"] == 2
    assert "dropped: no camera(s) [3]" in row["notes"]
    assert (
        "1 capture(s) dropped"
        in json.loads((tmp_path / "a" / "run.json").read_text())["warnings"][0]
    )
    res = _replay_logged(path, tmp_path / "b", "--strict")[0]
    assert res.exit_code == 2 and "strict checking refuses it" in res.output


def _replay_logged(path, out, *options):
    """``replay --segmenter logged`` of one recording: the result, and its trials.csv
    row when it succeeded."""
    res = CliRunner().invoke(
        main, ["replay", str(path), "--segmenter", "logged", *options, "--out", str(out)]
    )
    if "--strict" not in options:
        assert res.exit_code == 0, res.output
    return res, (pd.read_csv(out / "trials.csv").iloc[0] if res.exit_code == 0 else None)


def _rewrite(path, out, edit, without=(), empty=()):
    """A copy of the ROS 1 bag ``path`` with each message replaced by what
    ``edit(topic, t, msg, start_ns)`` returns: (t, msg) pairs (msg deserialised); the
    topics ``without`` are left out whole (no connection), and the (topic, type) pairs
    ``empty`` added as connections without messages."""
    from rosbags.rosbag1 import Reader, Writer

    from mts_eval.layout.rig import msg_texts
    from mts_eval.layout.typestore import typestore_with

    store = typestore_with(msg_texts(RIG), ros1=True)
    with Reader(path) as r, Writer(out) as w:
        conns = {
            c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in r.connections
            if c.topic not in without
        }
        for topic, msgtype in empty:
            w.add_connection(topic, msgtype, typestore=store)
        for c, t, raw in r.messages():
            if c.topic in without:
                continue
            msg = store.deserialize_ros1(raw, c.msgtype)
            for t_out, m in edit(c.topic, t, msg, r.start_time):
                w.write(conns[c.id], t_out, store.serialize_ros1(m, c.msgtype))
    return out


def test_doctor_warns_of_a_dropped_capture_a_gap_and_a_camera_a_few_mm_off(tmp_path):
    """An image missing from one camera (its capture's other 8 cannot be matched), captures
    missing for 200 ms (4 periods of 50 ms), and a camera whose tf frame lies 3 mm from the
    geometry's offset each make doctor warn; 0.9 mm (under the 1 mm tolerance) passes."""
    path = write(tmp_path, "ros1", make_trial(n_steps=10, labels=False))
    period = 50_000_000

    def broken(topic, t, msg, t0):
        k = round((t - t0) / period)
        if 3 <= k <= 5 or (k == 8 and topic == "/pi_camera_2/rgb_image"):
            return []
        return [(t, msg)]

    checks = {c.name: c for c in doctor(_rewrite(path, tmp_path / "b.bag", broken), RIG)}
    assert checks["sync"].status == "WARN" and "8 unmatched images" in checks["sync"].detail
    assert checks["gaps"].status == "WARN" and "longest 200.0 ms" in checks["gaps"].detail
    plain = {c.name: c for c in doctor(path, RIG)}
    assert plain["sync"].status == plain["gaps"].status == "PASS"
    for shift_mm, status in ((3.0, "WARN"), (0.9, "PASS")):
        offsets = GEOM.offsets.copy()
        offsets[7, 0] += shift_mm / 1e3
        moved = replace(GEOM, offsets=offsets)
        bag = write_trial(
            tmp_path / f"{shift_mm}.bag", "ros1", make_trial(n_steps=2), RIG, moved, {}
        )
        frames = {c.name: c for c in doctor(bag, RIG)}["camera-frames"]
        assert frames.status == status, frames.detail
        res = _replay_logged(bag, tmp_path / f"r{shift_mm}")[0]  # and replay says it too
        said = f"the recordings' tf puts the cameras up to {shift_mm:.1f} mm from" in res.output
        assert said == (status == "WARN")


def test_doctor_imports_only_a_recording_whose_checks_pass(tmp_path):
    """Without tf the pose check fails, and the import (which would fail on it too) is not
    tried: one FAIL, not two."""
    path = write(tmp_path, "ros1", make_trial(n_steps=3))
    no_tf = _rewrite(
        path, tmp_path / "n.bag", lambda topic, t, msg, t0: [] if "tf" in topic else [(t, msg)]
    )
    checks = doctor(no_tf, RIG)
    assert [c.name for c in checks if c.status == "FAIL"] == ["pose"]
    assert "import" not in {c.name for c in checks}


def test_the_depth_cameras_own_clock_size_and_gaps_leave_the_captures_alone(tmp_path):
    """The naive baseline's depth topic comes from the RGB-D camera: its own rate, size
    and clock. Before, it was one more stream of every capture: a depth frame it missed
    dropped that capture's nine images, and a depth image of another size than the
    reference camera's refused every step. It is not read now."""
    path = write(tmp_path, "ros1", make_trial(n_steps=6, depth=True))

    def missed(topic, t, msg, t0):
        return [] if topic == RIG.depth_topic and (t - t0) // 50_000_000 == 2 else [(t, msg)]

    def realsense(topic, t, msg, t0):
        if topic != RIG.depth_topic:
            return [(t, msg)]
        msg.height, msg.width, msg.step = 48, 64, 64 * 4
        msg.data = np.zeros(48 * 64 * 4, np.uint8)
        return [(t + 13_000_000, msg)]

    for name, edit in (("missed", missed), ("realsense", realsense)):
        src = open_trial(_rewrite(path, tmp_path / f"{name}.bag", edit), RIG)
        assert len(src.load()) == 6, name
        assert src.report.dropped_captures == [], name


def test_a_recording_of_several_trials_is_refused(tmp_path):
    """Two trials in one bag (bags merged, a session recorded whole) were read as one:
    the first trial record's id and condition, delta-A from the first trial's first view
    to the second's last, unsaid. Now one error line; a trial record repeated as it was
    (a latched topic published again) is one trial."""
    import copy

    path = write(tmp_path, "ros1", make_trial(n_steps=3))

    def second(topic, t, msg, t0, doc=None):
        if topic != RIG.trial_topic:
            return [(t, msg)]
        other = copy.deepcopy(msg)
        more = {"trial_id": "t0001-3dmts"} if doc is None else doc
        other.data = json.dumps({**json.loads(msg.data), **more})
        return [(t, msg), (t + 1, other)]

    res = CliRunner().invoke(main, ["doctor", str(_rewrite(path, tmp_path / "two.bag", second))])
    assert res.exit_code == 1 and "2 different trial records (embedded-id, t0001-3dmts)" in (
        res.output
    ), res.output
    with pytest.raises(MtsError, match="holds several trials, which would be scored as one"):
        open_trial(tmp_path / "two.bag", RIG)

    def again(topic, t, msg, t0):
        return second(topic, t, msg, t0, doc={})

    assert open_trial(_rewrite(path, tmp_path / "again.bag", again), RIG).trial_id == "embedded-id"


def test_a_label_image_of_other_values_than_the_labels_is_refused(tmp_path):
    """Label images hold 0 background, 1 target, 2 occluder, 3 stem. A 0/255 mask on the
    label topic had no pixel of label 1: ground truth read p = 0 at every camera, and
    3DMTS stopped at once (no target), unsaid. Now one line naming the topic and value."""
    path = write(tmp_path, "ros1", make_trial(n_steps=2))

    def binary(topic, t, msg, t0):
        if topic.endswith("/labels"):
            msg.data = np.where(np.asarray(msg.data) > 0, 255, 0).astype(np.uint8)
        return [(t, msg)]

    src = open_trial(_rewrite(path, tmp_path / "mask.bag", binary), RIG)
    with pytest.raises(MtsError, match=r"labels at .* label image holds 255: labels are 0"):
        src.load()


def _merge(out, *parts):
    """A ROS 1 bag of the messages of each (bag, keep(topic)) part."""
    from rosbags.rosbag1 import Reader, Writer

    with Writer(out) as w:
        conns = {}
        for path, keep in parts:
            with Reader(path) as r:
                for c, t, raw in r.messages():
                    if keep(c.topic):
                        if c.topic not in conns:
                            conns[c.topic] = w.add_connection(
                                c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest
                            )
                        w.write(conns[c.topic], t, raw)
    return out


def test_cameras_are_read_alike_and_a_mix_is_said(tmp_path):
    """Camera 3 lacks its raw topic. Where every camera has a JPEG topic, every camera is
    read from it (before: camera 3 from JPEG, the others raw); where only camera 3 has one,
    the mix is counted, noted, said and WARNed (before: silent). JPEG shifts p, and a
    shift in one camera only biases the gradient's differences."""
    trial = make_trial(n_steps=3)
    raw, jpeg = write(tmp_path, "ros1", trial), write(tmp_path, "ros1", trial, True, "jpeg")
    no_raw3 = (raw, lambda t: t != "/pi_camera_3/rgb_image")
    all_jpeg = _merge(tmp_path / "all.bag", no_raw3, (jpeg, lambda t: "compressed" in t))
    src = open_trial(all_jpeg, RIG)
    src.load()
    assert all("compressed" in t for t in src.report.camera_topics)
    assert src.report.check_notes()["cameras"] == []
    one = _merge(tmp_path / "one.bag", no_raw3, (jpeg, lambda t: t.startswith("/pi_camera_3/")))
    res, row = _replay_logged(one, tmp_path / "logged")
    assert row["mixed_source_cameras"] == 0  # p as logged: the images' topics do not matter
    res = CliRunner().invoke(main, ["replay", str(one), "--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    assert "1 camera(s) read from another kind of topic" in res.output
    row = pd.read_csv(tmp_path / "a" / "trials.csv").iloc[0]
    assert row["mixed_source_cameras"] == 1
    assert "[3] from /pi_camera_{i}/image_raw/compressed" in row["notes"]
    checks = {c.name: c for c in doctor(one, RIG)}
    assert checks["cameras"].status == "WARN" and "2 kinds of topic" in checks["cameras"].detail
    assert checks["images"].status == "PASS" and checks["images"].detail.endswith("8UC3, jpeg")
    assert {c.name: c for c in doctor(raw, RIG)}["cameras"].status == "PASS"


def test_cameras_of_another_image_size_are_refused(tmp_path):
    """Camera 3 gives its images at half the size: the same view at another resolution
    segments to another p. doctor said FAIL, but replay went on silently; now it refuses
    the trial with one line naming the step and the sizes."""
    import cv2

    trial = make_trial(n_steps=3, size=(64, 48))
    half = [
        replace(
            s,
            images=tuple(
                replace(im, rgb=cv2.resize(im.rgb, (32, 24))) if im.index == 3 else im
                for im in s.images
            ),
        )
        for s in trial.steps
    ]
    path = write(tmp_path, "ros1", replace(trial, steps=tuple(half)))
    res = CliRunner().invoke(main, ["replay", str(path), "--out", str(tmp_path / "a")])
    assert res.exit_code != 0 and not (tmp_path / "a").exists()
    assert (
        f"{path}: step 0: the cameras' images differ in size (64x48: camera(s) "
        "[0, 1, 2, 4, 5, 6, 7, 8]; 32x24: camera(s) [3])" in res.output
    )
    assert "Traceback" not in res.output
    images = {c.name: c for c in doctor(path, RIG)}["images"]
    assert images.status == "FAIL" and "cameras differ in size" in images.detail


def test_a_dead_camera_is_said(tmp_path):
    """Camera 3 gives black images: its p = 0 pulls the gradient toward the others, and
    before, nothing said so. Now replay counts the one-colour images and names the camera."""
    from dataclasses import replace

    import pandas as pd

    trial = make_trial(n_steps=3)
    black = [
        replace(
            s,
            images=tuple(
                replace(im, rgb=np.zeros_like(im.rgb)) if im.index == 3 else im for im in s.images
            ),
        )
        for s in trial.steps
    ]
    path = write(tmp_path, "ros1", replace(trial, steps=tuple(black)))
    res = CliRunner().invoke(main, ["replay", str(path), "--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    assert "3 camera image(s) of one colour throughout scored p = 0" in res.output
    row = pd.read_csv(tmp_path / "a" / "trials.csv").iloc[0]
    assert row["uniform_images"] == 3 and "(camera 3: 3)" in row["notes"]
    res = CliRunner().invoke(
        main,
        ["replay", str(write(tmp_path, "ros1", trial, name="ok")), "--out", str(tmp_path / "b")],
    )
    assert res.exit_code == 0 and "one colour" not in res.output


def test_a_pose_from_outside_tf_span_is_said_and_strict_refuses_it(tmp_path):
    """tf and the joint states begin one capture late: the first capture's pose and joints
    are the nearest samples, 50 ms away (tolerance 25 ms). Before, this passed silently
    (doctor said PASS); now doctor warns, replay says so and counts it, strict refuses."""
    path = write(tmp_path, "ros1", make_trial(n_steps=4))
    late = _rewrite(
        path,
        tmp_path / "late.bag",
        lambda topic, t, msg, t0: (
            [] if topic in ("/tf", "/joint_states") and t < t0 + 25_000_000 else [(t, msg)]
        ),
    )
    checks = {c.name: c for c in doctor(late, RIG)}
    assert checks["pose-sync"].status == "WARN" and checks["joint-sync"].status == "WARN"
    assert "1 capture(s) from a sample further than the tolerance" in checks["pose-sync"].detail
    assert {c.name: c for c in doctor(path, RIG)}["pose-sync"].status == "PASS"
    res, row = _replay_logged(late, tmp_path / "a")
    assert "1 capture(s) took their pose or joints from a sample further" in res.output
    assert row["far_samples"] == 1 and row["recorded_steps"] == 3
    assert "pose and joints from the nearest sample, 50.0 ms away (tolerance 25 ms)" in row["notes"]
    res = _replay_logged(late, tmp_path / "b", "--strict")[0]
    assert res.exit_code == 2 and "strict checking refuses it" in res.output


def test_camera_frames_that_are_not_the_arrays_offsets_are_said(tmp_path):
    """A recording whose tf puts the cameras in the PyRep layout (other numbering and
    signs), replayed with the rig's harvey-2019 offsets: before, the gradient silently
    used offsets where the images were not taken. Now doctor warns, and replay gives
    offset_error_mm and a warning line; with the matching geometry it is 0."""
    import pandas as pd

    path = write_trial(
        tmp_path / "t.bag", "ros1", make_trial(n_steps=3), RIG, get_geometry("pyrep-grid"), {}
    )
    frames = next(c for c in doctor(path, RIG) if c.name == "camera-frames")
    assert frames.status == "WARN" and "9 camera frame(s) in tf, at most" in frames.detail
    assert (
        next(
            c
            for c in doctor(write(tmp_path, "ros1", make_trial(n_steps=3)), RIG)
            if c.name == "camera-frames"
        ).status
        == "PASS"
    )
    # camera 0: PyRep (-0.03, +0.03, 0.03) m against harvey-2019 (+0.027, +0.027, 0.03) m
    for geometry, error in (("harvey-2019", math.hypot(57, 3)), ("pyrep-grid", 0.0)):
        out = tmp_path / geometry
        args = ["replay", str(path), "--segmenter", "logged", "--geometry", geometry]
        res = CliRunner().invoke(main, [*args, "--out", str(out)])
        assert res.exit_code == 0, res.output
        row = pd.read_csv(out / "trials.csv").iloc[0]
        assert row["offset_error_mm"] == pytest.approx(error, abs=1e-6)
        assert ("the recordings' tf puts the cameras up to" in res.output) == (error > 0)


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros2-sqlite3"])
def test_a_file_inside_a_ros2_bag_folder_reads_the_folder(tmp_path, fmt):
    """Pointing at the .mcap/.db3 inside a bag folder keeps the folder's metadata (the
    trial's embedded id and condition), instead of silently losing it."""
    folder = write(tmp_path, fmt, make_trial(n_steps=2))
    inner = next(f for f in folder.iterdir() if f.suffix in (".mcap", ".db3"))
    back = open_trial(inner, RIG).load()
    assert (back.trial_id, back.condition) == ("embedded-id", META["condition"])
    info = recording_info(inner)
    assert info["storage"] in ("mcap", "sqlite3") and "ros1" not in info["container"]


def test_values_a_replay_assumes_are_said(tmp_path):
    """A bag that records no method and no stopping settings, replayed without a rig
    chosen or named by a manifest: one warning line names the values assumed (the default
    rig first: it was not said), and trials.csv keeps them per trial."""
    import pandas as pd

    path = write_trial(tmp_path / "bare.bag", "ros1", make_trial(n_steps=3), RIG, GEOM, {})
    res = CliRunner().invoke(
        main,
        ["replay", str(path), "--segmenter", "logged", "--eps", "1", "--out", str(tmp_path / "r")],
    )
    assert res.exit_code == 0, res.output
    line = next(x for x in res.output.splitlines() if "assumed" in x)
    assert line.startswith(
        "warning: 1 trial(s): assumed rig harvey-2019 (none chosen or named), method 3dmts, "
        "gradient relative"
    )
    assert "eps" not in line  # given by option, not assumed
    row = pd.read_csv(tmp_path / "r" / "trials.csv").iloc[0]
    assert "p_max 0.4" in row["assumed"] and "method 3dmts assumed" in row["notes"]
    assert "rig harvey-2019" in row["assumed"]
    res = CliRunner().invoke(main, ["replay", str(path), "--segmenter", "logged", "--rig",
                                    "harvey-2019", "--out", str(tmp_path / "r2")])  # fmt: skip
    assert res.exit_code == 0 and "assumed rig" not in res.output, res.output


def test_an_authors_file_with_one_weight_records_w1_only(tmp_path):
    """weights = [w1] was read as w2 = 0, and replay took that as recorded; now w2 is
    not recorded, so the replay assumes it and says so."""
    import pandas as pd
    from scipy.io import savemat

    fields = authors_fields(make_trial(n_steps=3, labels=False)) | {"weights": np.array([0.7])}
    savemat(tmp_path / "trial.mat", fields)
    assert open_trial(tmp_path / "trial.mat", RIG).condition["w1"] == pytest.approx(0.7)
    assert "w2" not in open_trial(tmp_path / "trial.mat", RIG).condition
    res = CliRunner().invoke(
        main, ["replay", str(tmp_path / "trial.mat"), "--out", str(tmp_path / "r")]
    )
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "r" / "trials.csv").iloc[0]
    assert "w2" in row["assumed"] and "w1" not in row["assumed"]


def test_the_authors_trial_field_does_not_replace_the_trial_id(tmp_path):
    """One trial id everywhere (the file name here); the file's own number is kept."""
    import pandas as pd
    from scipy.io import savemat

    fields = {**authors_fields(make_trial(n_steps=2, labels=False)), "trial": 7}
    savemat(tmp_path / "run-a.mat", fields)
    res = CliRunner().invoke(
        main,
        [
            "replay",
            str(tmp_path / "run-a.mat"),
            "--segmenter",
            "hsv-threshold",
            "--out",
            str(tmp_path / "r"),
        ],
    )
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "r" / "trials.csv").iloc[0]
    assert row["trial"] == "run-a" and row["authors_trial"] == 7
    steps = pd.read_parquet(tmp_path / "r" / "steps.parquet")
    assert set(steps["trial"]) == {"run-a"}


def test_info_and_doctor_count_what_is_there(tmp_path):
    """A metadata.yaml with doubled counts was shown as the truth: count the messages,
    and say where the metadata disagrees."""
    path = write(tmp_path, "ros2-sqlite3", make_trial(n_steps=3))
    meta = path / "metadata.yaml"
    meta.write_text(meta.read_text().replace("message_count: 3\n", "message_count: 6\n"))
    res = CliRunner().invoke(main, ["info", "--json", str(path)])
    (info,) = json.loads(res.stdout)
    assert {t["count"] for t in info["topics"] if "pi_camera" in t["topic"]} == {3}
    assert info["count_disagreements"] and {d["said"] for d in info["count_disagreements"]} == {6}
    assert "warning:" in res.stderr and "it holds 3" in res.stderr
    checks = {c.name: c for c in doctor(path, RIG)}
    assert checks["counts"].status == "WARN" and "images each" in checks["cameras"].detail
    assert "(3-3 images each)" in checks["cameras"].detail


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros2-sqlite3"])
def test_a_bag_folder_without_metadata_says_how_to_repair_it(tmp_path, fmt):
    path = write(tmp_path, fmt, make_trial(n_steps=2))
    (path / "metadata.yaml").unlink()
    for arg in (path, *path.glob("*.db3")):
        res = CliRunner().invoke(main, ["info", str(arg)])
        assert res.exit_code == 2 and "ros2 bag reindex" in res.output, res.output
        assert len(res.output.splitlines()) == 1


def test_a_folder_of_bags_or_of_nothing_is_not_a_recording(tmp_path):
    """A folder of ROS 1 bags was refused as holding "no bag files"."""
    folder = tmp_path / "bags"
    folder.mkdir()
    res = CliRunner().invoke(main, ["info", str(folder)])
    assert res.exit_code == 2 and "no .bag, .mcap or .db3 files" in res.output, res.output
    for k in range(2):
        write(tmp_path, "ros1", make_trial(n_steps=1)).rename(folder / f"t{k}.bag")
    res = CliRunner().invoke(main, ["replay", str(folder), "--out", str(tmp_path / "r")])
    assert res.exit_code == 2 and "a folder of 2 ROS 1 bag(s) (t0.bag, t1.bag)" in res.output
    assert str(folder / "*.bag") in res.output and not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("ref_pixel_size", "abc", "field 'ref_pixel_size' is not numeric"),
        ("ee_pose", np.ones((4, 2)), "field 'ee_pose' must have rows of 6 or 7 values"),
        ("weights", "x", "field 'weights' is not numeric"),
        ("gradient", "x", "field 'gradient' is not numeric"),
        ("images", np.ones((2, 2)), "field 'images' must hold 9 cameras x 4 steps"),
    ],
)
def test_a_malformed_mat_field_is_one_line_naming_it(tmp_path, field, value, message):
    from scipy.io import savemat

    savemat(
        tmp_path / "t.mat", {**authors_fields(make_trial(n_steps=4, labels=False)), field: value}
    )
    with pytest.raises(MtsError, match=message):
        open_trial(tmp_path / "t.mat", RIG).load()


def test_a_mat_file_that_crashes_scipy_is_one_line(tmp_path):
    """scipy.io.loadmat segfaults on some corrupt files (found by the fuzz suite: 100
    flipped bits): the file is read in a child process, so the crash is an error line."""
    from scipy.io import savemat

    from mts_eval.importers.authors import _loadmat_isolated

    savemat(tmp_path / "t.mat", authors_fields(make_trial(n_steps=3, size=(32, 24), labels=False)))
    data = bytearray((tmp_path / "t.mat").read_bytes())
    rng = np.random.default_rng(0)  # the fuzz suite's flip100-0 mutant
    for pos in rng.integers(0, len(data), 100):
        data[pos] ^= 1 << int(rng.integers(8))
    (tmp_path / "bad.mat").write_bytes(bytes(data))
    with pytest.raises(MtsError, match=r"bad\.mat: not a readable \.mat file"):
        _loadmat_isolated(tmp_path / "bad.mat")
    assert set(_loadmat_isolated(tmp_path / "t.mat")) >= {"images", "ee_pose"}


def _gantry_urdf(path):
    """A 6-joint gantry (x, y, z slides, then z, y, x rotations) with the array 5 cm out."""
    joints = [
        ("px", "prismatic", "1 0 0"),
        ("py", "prismatic", "0 1 0"),
        ("pz", "prismatic", "0 0 1"),
        ("rz", "revolute", "0 0 1"),
        ("ry", "revolute", "0 1 0"),
        ("rx", "revolute", "1 0 0"),
    ]
    links = ["base"] + [f"l{k}" for k in range(len(joints))] + ["cam"]
    xml = ['<?xml version="1.0"?>', '<robot name="gantry">']
    xml += [f'  <link name="{n}"/>' for n in links]
    for k, (name, kind, axis) in enumerate(joints):
        xml.append(
            f'  <joint name="{name}" type="{kind}"><parent link="{links[k]}"/>'
            f'<child link="{links[k + 1]}"/><origin xyz="0 0 0" rpy="0 0 0"/>'
            f'<axis xyz="{axis}"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
        )
    xml.append(
        '  <joint name="mount" type="fixed"><parent link="l5"/><child link="cam"/>'
        '<origin xyz="0.05 0 0" rpy="0 0 0"/></joint>'
    )
    path.write_text("\n".join([*xml, "</robot>"]) + "\n")


def test_a_rig_with_its_own_robot(tmp_path):
    """m(q) comes from the robot the rig names (a URDF beside the profile), not from the
    shipped UR5; with the UR5, the gantry's joints give no m, which is said, not silent."""
    from importlib import resources

    from mts_eval.kinematics import Robot

    _gantry_urdf(tmp_path / "gantry.urdf")
    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    text = text.replace('name = "harvey-2019"', 'name = "gantry"')
    text = text.replace('urdf = "ur5-lift"', 'urdf = "gantry.urdf"')
    text = text.replace('robot_frame = "camera_link"', 'robot_frame = "cam"')
    (tmp_path / "gantry.toml").write_text(text)
    rig = get_rig(str(tmp_path / "gantry.toml"))
    names = ("px", "py", "pz", "rz", "ry", "rx")
    base = make_trial(n_steps=3, labels=False)
    steps = tuple(
        replace(
            s,
            joint_names=names,
            joint_positions=np.array([0.5, 0.1 * k, 0.2, 0.1, 0.2 + 0.1 * k, 0.3]),
        )
        for k, s in enumerate(base.steps)
    )
    write_trial(tmp_path / "t.bag", "ros1", replace(base, steps=steps), rig, GEOM, META)
    out = tmp_path / "r"
    replay = ["replay", str(tmp_path / "t.bag"), "--segmenter", "logged", "--w1", "1", "--w2"]
    rig_args = ["--rig", str(tmp_path / "gantry.toml")]
    res = CliRunner().invoke(main, [*replay, "0.5", *rig_args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "no joint states" not in res.output
    got = pd.read_parquet(out / "steps.parquet").sort_values("step")
    robot = Robot(tmp_path / "gantry.urdf", "cam")
    for k, s in enumerate(steps):
        want = robot.camera_manipulabilities(s.joint_positions, GEOM.offsets, unreachable="zero")
        assert got.iloc[k]["m_ref"] == pytest.approx(want[GEOM.ref_index], rel=1e-9)
    res = CliRunner().invoke(main, [*replay, "0.5", "--out", str(tmp_path / "ur5")])
    assert res.exit_code == 0, res.output
    assert "m 0 (the joint states lack the rig's robot's joints)" in res.output


def test_a_rig_that_names_no_robot_has_the_shipped_one_said(tmp_path):
    """A profile without ``urdf`` gets m(q) of the shipped UR5-on-lift: where m is used
    (w2 > 0) that is a warning line and a record per trial; harvey-2019 names its robot
    (``ur5-lift``) and with w2 = 0 no robot is used, so neither says it."""
    from importlib import resources

    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    assert 'urdf = "ur5-lift"' in text
    text = text.replace('name = "harvey-2019"', 'name = "mine"').replace('urdf = "ur5-lift"', "")
    (tmp_path / "mine.toml").write_text(text)
    write_trial(tmp_path / "t.bag", "ros1", make_trial(n_steps=3), RIG, GEOM, META)
    said = "robot the shipped UR5-on-lift for m(q) (the rig profile names no urdf)"
    base = ["replay", str(tmp_path / "t.bag"), "--segmenter", "logged"]
    for rig, w2, warned in (("mine.toml", "0.5", True), ("harvey-2019", "0.5", False)):
        for weights, expect in ((["--w2", w2], warned), (["--w2", "0"], False)):
            out = tmp_path / f"r-{rig}-{weights[1]}"
            rig_arg = str(tmp_path / rig) if rig.endswith(".toml") else rig
            res = CliRunner().invoke(main, [*base, *weights, "--rig", rig_arg, "--out", str(out)])
            assert res.exit_code == 0, res.output
            assert (said in res.output) == expect, (rig, weights, res.output)
            row = pd.read_csv(out / "trials.csv").iloc[0]
            assert ("UR5-on-lift" in str(row["assumed"])) == expect


def test_a_rig_that_does_not_say_8uc3s_channel_order_has_it_said(tmp_path):
    """8UC3 names no channel order: a profile without ``bgr_encodings`` reads it as BGR
    (OpenCV's) and says so, once per trial (warning line, trials' assumed and notes);
    ``bgr_encodings = []`` reads it as RGB, which swaps the target's red for blue."""
    from importlib import resources

    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    lines = [x for x in text.splitlines() if not x.startswith("bgr_encodings")]
    unsaid = "\n".join(lines).replace('name = "harvey-2019"', 'name = "unsaid"')
    (tmp_path / "unsaid.toml").write_text(unsaid)
    (tmp_path / "rgb.toml").write_text(
        unsaid.replace('name = "unsaid"', 'name = "rgb"\nbgr_encodings = []')
    )
    from mts_eval.bench.imports import bench_trial  # the simulator's views of a pepper

    write_trial(tmp_path / "t.bag", "ros1", bench_trial(2, size=64), RIG, GEOM, META)
    said = "8UC3 channel order BGR (the rig profile does not say: bgr_encodings)"
    p0 = {}
    for rig in ("unsaid", "rgb", "harvey-2019"):
        out = tmp_path / f"r-{rig}"
        rig_arg = rig if rig == "harvey-2019" else str(tmp_path / f"{rig}.toml")
        res = CliRunner().invoke(
            main, ["replay", str(tmp_path / "t.bag"), "--rig", rig_arg, "--out", str(out)]
        )
        assert res.exit_code == 0, res.output
        assert (said in res.output) == (rig == "unsaid"), (rig, res.output)
        row = pd.read_csv(out / "trials.csv").iloc[0]
        assert (said in str(row["assumed"])) == (rig == "unsaid")
        p0[rig] = row["p_0"]
    assert p0["unsaid"] == p0["harvey-2019"] > 0.01 > p0["rgb"]
    images = {  # doctor says it too
        rig: next(
            c
            for c in doctor(tmp_path / "t.bag", get_rig(str(tmp_path / f"{rig}.toml")))
            if c.name == "images"
        )
        for rig in ("unsaid", "rgb")
    }
    assert images["unsaid"].status == "WARN" and "8UC3 read as BGR" in images["unsaid"].detail
    assert images["rgb"].status == "PASS"


def test_doctor_suggests_the_recordings_own_topics(tmp_path):
    """A recording with renamed topics: doctor names the camera pattern and the joint
    states it does have, in the spelling a rig profile takes."""
    from importlib import resources

    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    text = text.replace('name = "harvey-2019"', 'name = "renamed"')
    text = text.replace(
        '["/pi_camera_{i}/rgb_image", "/pi_camera_{i}/image_raw/compressed"]',
        '["/array/cam{i}/image_raw"]',
    ).replace('joint_states = "/joint_states"', 'joint_states = "/arm/joint_states"')
    (tmp_path / "renamed.toml").write_text(text)
    renamed = get_rig(str(tmp_path / "renamed.toml"))
    write_trial(tmp_path / "t.bag", "ros1", make_trial(n_steps=2), renamed, GEOM, META)
    checks = {c.name: c for c in doctor(tmp_path / "t.bag", RIG)}
    assert checks["cameras"].status == "FAIL"
    assert 'camera_topics = ["/array/cam{i}/image_raw"]' in checks["cameras"].detail
    assert "(i = 0..8)" in checks["cameras"].detail
    assert "JointState topics here: /arm/joint_states" in checks["joints"].detail
    assert all(c.status in ("PASS", "INFO") for c in doctor(tmp_path / "t.bag", renamed))


def test_rig_init_and_show_round_trip(tmp_path):
    """rig init writes a template that loads as it is, and every commented optional line
    loads when uncommented; rig show prints TOML that --rig reads back unchanged."""
    runner = CliRunner()
    text = runner.invoke(main, ["rig", "init", "mine"]).output
    (tmp_path / "mine.toml").write_text(text)
    assert get_rig(str(tmp_path / "mine.toml")).name == "mine"
    optional = [ln[2:] for ln in text.splitlines() if ln.startswith("# ") and " = " in ln]
    assert len(optional) >= 15
    for line in optional:
        key = line.split(" = ")[0]
        if key in ("urdf", "msg_dir"):
            continue  # name files that a real rig would have
        (tmp_path / "one.toml").write_text(text.replace("# " + line, line))
        get_rig(str(tmp_path / "one.toml"))
    shown = runner.invoke(main, ["rig", "show", "harvey-2019"]).output
    (tmp_path / "h.toml").write_text(shown)
    again = get_rig(str(tmp_path / "h.toml"))
    assert {**again.to_dict(), "source_file": ""} == {**RIG.to_dict(), "source_file": ""}


def test_a_shipped_rig_is_read_once_and_each_caller_has_its_own(tmp_path):
    """get_rig keeps a shipped profile once read; what one caller changes in its pose the
    next does not see. A profile file is read anew each time (it may have changed)."""
    first = get_rig("harvey-2019")
    first.pose["child"] = "elsewhere"
    assert get_rig("harvey-2019").pose == RIG.pose != first.pose
    path = tmp_path / "r.toml"
    path.write_text(CliRunner().invoke(main, ["rig", "show", "harvey-2019"]).output)
    assert get_rig(str(path)).sync_tolerance == RIG.sync_tolerance
    path.write_text(path.read_text().replace("sync_tolerance = ", "sync_tolerance = 0.5 #"))
    assert get_rig(str(path)).sync_tolerance == 0.5


@settings(max_examples=40, deadline=None)
@given(
    st.dictionaries(
        st.text(min_size=1, max_size=12),
        st.one_of(st.text(max_size=20), st.floats(allow_nan=False), st.integers(-1000, 1000)),
        max_size=4,
    )
)
def test_manifest_round_trip(condition):
    """Whatever a condition holds (keys with spaces, quotes, newlines, any float) the
    manifest written reads back the same. The hand-made TOML writer wrote a key with a
    space unquoted: a manifest mts-eval could not read back."""
    import tempfile

    from mts_eval.layout.manifest import read_manifest

    header = {"name": "any", "rig": "harvey-2019", "seed": 3}
    entry = {"recording": "a b/t 0.bag", "trial_id": 'say "hi"', "condition": condition}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "manifest.toml"
        write_manifest(path, header, [entry])
        doc, (inp,) = read_manifest(path)
    assert doc == header and inp.path == Path(tmp) / "a b/t 0.bag"
    assert inp.overrides == {"trial_id": 'say "hi"', "condition": condition}


def test_joint_states_of_two_publishers_give_the_robots_m(tmp_path):
    """The lift's joint published apart from the UR5's six, 5 ms after each capture, on one
    /joint_states topic (as two drivers would), and a gripper's efforts (no positions).
    Before, a capture took the nearer message whole: the arm's six joints without the
    lift, so m(q) could not be computed and counted as 0 for the whole trial. Now the
    sets are merged by name (the efforts skipped) and the replay's f equals that of the
    recording with one message per capture."""

    def split_joints(topic, t, msg, t0):
        if topic != "/joint_states":
            return [(t, msg)]
        lift = msg.name.index("lift_joint")
        arm = [i for i in range(len(msg.name)) if i != lift]
        pos = msg.position
        arm_msg = replace(msg, name=[msg.name[i] for i in arm], position=pos[arm])
        stamp = replace(msg.header.stamp, nanosec=msg.header.stamp.nanosec + 5_000_000)
        lift_msg = replace(
            msg,
            header=replace(msg.header, stamp=stamp),
            name=["lift_joint"],
            position=pos[[lift]] + 0.01 * 0.1,  # its position 5 ms later
        )
        effort_only = replace(msg, name=["gripper"], position=np.zeros(0), effort=np.ones(1))
        return [(t, arm_msg), (t + 1_000_000, effort_only), (t + 5_000_000, lift_msg)]

    path = write(tmp_path, "ros1", make_trial(n_steps=4))
    split = _rewrite(path, tmp_path / "split.bag", split_joints)
    sync = {c.name: c for c in doctor(split, RIG)}["joint-sync"]
    assert sync.status == "PASS" and "2 sets of joint names merged" in sync.detail
    assert "4 message(s) with names but no positions skipped" in sync.detail  # effort only
    rows = [_replay_logged(p, tmp_path / p.stem, "--w2", "0.2")[1] for p in (path, split)]
    assert "m = 0" not in str(rows[1]["notes"]) and rows[1]["f_N"] == rows[0]["f_N"]
    one, two = (pd.read_parquet(tmp_path / p.stem / "steps.parquet") for p in (path, split))
    assert (one["m_ref"] > 0.2).all()
    assert two["m_ref"].to_numpy() == pytest.approx(one["m_ref"].to_numpy(), abs=1e-12)


@pytest.mark.parametrize("scale", [0.7, 1.004])
def test_a_quaternion_that_is_no_rotation_is_refused(tmp_path, scale):
    """tf2 ignores a transform whose quaternion is not of unit length (within 0.01 of its
    squared norm) and normalises the rest. Before, mts-eval normalised every one, so a
    corrupt rotation became some pose without a word. Now a lookup through that edge
    is one error line; one within tolerance is normalised and gives the same pose."""
    from dataclasses import replace as rep

    def scaled(topic, t, msg, t0):
        if topic == "/tf" and t > t0 + 60_000_000:  # the third capture's pose
            q = msg.transforms[0].transform.rotation
            big = rep(q, x=q.x * scale, y=q.y * scale, z=q.z * scale, w=q.w * scale)
            tr = rep(msg.transforms[0].transform, rotation=big)
            msg = rep(msg, transforms=[rep(msg.transforms[0], transform=tr)])
        return [(t, msg)]

    path = write(tmp_path, "ros1", make_trial(n_steps=3))
    bad = _rewrite(path, tmp_path / "q.bag", scaled)
    res = CliRunner().invoke(
        main, ["replay", str(bad), "--segmenter", "logged", "--out", str(tmp_path / "r")]
    )
    if scale == 0.7:
        assert res.exit_code == 2 and "Traceback" not in res.output
        assert (
            "q.bag: /tf at t=" in res.output
            and "harvey_base_link -> pi_camera_link: quaternion" in res.output
            and "of norm 0.7 is not a rotation" in res.output
        )
        assert not (tmp_path / "r").exists()
    else:
        assert res.exit_code == 0, res.output
        got, want = (open_trial(p, RIG).load().steps[2].ee_pose for p in (bad, path))
        assert got == pytest.approx(want, abs=1e-12)


def test_a_grey_jpeg_camera_is_refused(tmp_path):
    """A mono JPEG on a camera's CompressedImage topic decodes as grey colour, where every
    colour segmenter scores p = 0: raw mono8 was refused, the compressed form was not."""
    import cv2

    grey = cv2.imencode(".jpg", np.indices((24, 32)).sum(0).astype(np.uint8) * 4)[1].tobytes()

    def mono(topic, t, msg, t0):
        if topic == "/pi_camera_2/image_raw/compressed":
            msg = replace(
                msg, format="mono8; jpeg compressed mono8", data=np.frombuffer(grey, np.uint8)
            )
        return [(t, msg)]

    path = write(tmp_path, "ros1", make_trial(n_steps=2, labels=False), compressed=True)
    res = CliRunner().invoke(
        main,
        ["replay", str(_rewrite(path, tmp_path / "g.bag", mono)), "--out", str(tmp_path / "r")],
    )
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert "g.bag: /pi_camera_2/image_raw/compressed at t=" in res.output
    assert "is grey: a camera of the array must give colour images" in res.output
    assert (
        CliRunner().invoke(main, ["replay", str(path), "--out", str(tmp_path / "ok")]).exit_code
        == 0
    )


def test_captures_the_controller_did_not_log_are_said(tmp_path):
    """The cameras capture at 20 Hz while the controller logs a step every other capture
    (the arm moves in between). With the rig's steps = "captures" every capture became a
    step, so the stop window, k_max and the step count ran over captures, without a
    word. Now doctor warns and replay counts them; steps = "logged" keeps the four."""
    from importlib import resources

    def every_other(topic, t, msg, t0):
        logged = topic in ("/move_to_see_data", "/mts/controller")
        return [] if logged and (t - t0) // 50_000_000 % 2 else [(t, msg)]

    path = write(tmp_path, "ros1", make_trial(n_steps=8))
    bag = _rewrite(path, tmp_path / "moving.bag", every_other)
    checks = {c.name: c for c in doctor(bag, RIG)}
    assert (
        checks["logged-steps"].status == "WARN" and "4 of 8 steps" in checks["logged-steps"].detail
    )
    assert "logged-steps" not in {c.name for c in doctor(path, RIG)}

    def replay(out, *options):
        res = CliRunner().invoke(main, ["replay", str(bag), *options, "--out", str(out)])
        assert res.exit_code == 0, res.output
        return res, pd.read_csv(out / "trials.csv").iloc[0]

    res, row = replay(tmp_path / "a")
    assert (
        "embedded-id: 4 step(s) without the controller's logged values where others" in res.output
    )
    assert row["unlogged_steps"] == 4 and "4 of 8 step(s) without the controller's" in row["notes"]
    text = (resources.files("mts_eval") / "layout/rigs/harvey-2019.toml").read_text()
    (tmp_path / "logged.toml").write_text(text.replace('steps = "captures"', 'steps = "logged"'))
    res, row = replay(tmp_path / "b", "--rig", str(tmp_path / "logged.toml"))
    assert (
        row["unlogged_steps"] == 0
        and row["recorded_steps"] == 3
        and "logged values" not in res.output
    )


def test_camera_poses_out_of_reach_are_counted_and_said(tmp_path):
    """With w2 > 0 a camera pose the arm cannot reach scores m = 0, the simulator's rule.
    Before, only the trial's notes said so; now it is counted and a warning line. An
    array of 1 m radius (the largest an array may have) puts every camera but the reference
    out of the UR5's reach."""
    path = write(tmp_path, "ros1", make_trial(n_steps=3))
    far = ["--w2", "0.2", "--geometry", "sphere:r=1,polar=30"]
    res, row = _replay_logged(path, tmp_path / "a", *far)
    assert row["unreachable_steps"] == 3 and "m = 0 for camera poses out of reach" in row["notes"]
    assert (
        "3 step(s) with a camera pose the arm cannot reach, where m = 0 was assumed" in res.output
    )
    res, row = _replay_logged(path, tmp_path / "b", "--w2", "0.2")
    assert row["unreachable_steps"] == 0 and "cannot reach" not in res.output


def test_centring_is_measured_against_the_images_own_size(tmp_path):
    """The rig's older trials are 640x480, its geometry says 224x224. The roll/pitch that
    centre the target were computed against the geometry's image centre, so a target at
    the centre of a 64x48 image read as 22 degrees off. Now against the image's own."""
    from mts_eval.model import LABEL_TARGET, GroundTruth

    trial = make_trial(n_steps=2, size=(64, 48))
    steps = []
    for k, s in enumerate(trial.steps):
        lab = np.zeros((48, 64), np.uint8)
        lab[20:28, 28 + 20 * k : 36 + 20 * k] = LABEL_TARGET  # centred, then 20 px right
        labels = {i: lab for i in range(9)}
        steps.append(replace(s, ground_truth=GroundTruth(labels)))
    path = write(tmp_path, "ros1", replace(trial, steps=tuple(steps)))
    res = CliRunner().invoke(
        main, ["replay", str(path), "--segmenter", "ground-truth", "--out", str(tmp_path / "r")]
    )
    assert res.exit_code == 0, res.output
    got = pd.read_parquet(tmp_path / "r" / "steps.parquet").sort_values("step")
    assert got["d_roll"].tolist() == pytest.approx([0.0, math.radians(62.2 * 19.5 / 64)])
    assert got["d_pitch"].tolist() == [0.0, 0.0]


def test_a_pose_bridged_across_a_hole_in_tf_is_said(tmp_path):
    """tf and the joint states stall for 8 of 20 captures (a hole of 450 ms where they
    come every 50 ms). Before, the captures in the hole were interpolated between its two
    ends without a word (doctor said PASS): a guess of where the arm was. Now they are
    bridged, counted in far_samples, said, and strict refuses them."""
    t_hole = (5 * 50_000_000, 12 * 50_000_000)

    def stall(topic, t, msg, t0):
        held = topic in ("/tf", "/joint_states") and t_hole[0] <= t - t0 <= t_hole[1]
        return [] if held else [(t, msg)]

    path = write(tmp_path, "ros1", make_trial(n_steps=20))
    bag = _rewrite(path, tmp_path / "stall.bag", stall)
    checks = {c.name: c for c in doctor(bag, RIG)}
    assert checks["pose-sync"].status == "WARN" and "bridged" in checks["pose-sync"].detail
    assert checks["joint-sync"].status == "WARN"
    assert {c.name: c for c in doctor(path, RIG)}["pose-sync"].status == "PASS"
    res, row = _replay_logged(bag, tmp_path / "a")
    assert row["far_samples"] == 8 and "8 capture(s) took their pose or joints" in res.output
    assert (
        "pose and joints interpolated across a hole in the samples, the nearer 50.0 ms away "
        "(tolerance 25 ms)" in row["notes"]
    )
    assert _replay_logged(bag, tmp_path / "b", "--strict")[0].exit_code == 2
    src = open_trial(bag, RIG)
    src.load()  # the largest gap of the trial, though the captures after the hole are exact
    assert src.report.pose_gap_ns == src.report.joint_gap_ns == 200_000_000


def _late(topics, dt_ns):
    """An edit that logs the messages of ``topics`` ``dt_ns`` after the others (their
    stamps unchanged): a publisher whose messages reach the recorder late."""
    return lambda topic, t, msg, t0: [(t + dt_ns if topic in topics else t, msg)]


@pytest.mark.parametrize("late", [("/tf",), ("/joint_states",)])
def test_a_capture_waits_for_a_late_pose_or_joint_state(tmp_path, late):
    """tf or the joint states reach the recorder 60 ms after the images they belong to
    (more than a frame period): a capture is read only once the stream has passed its
    time, so each pose and joint state is the capture's own sample ("exact"), not the
    previous capture's."""
    trial = make_trial(n_steps=5, size=(8, 6), labels=False)
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "late.bag", _late(late, 60_000_000))
    src = open_trial(bag, RIG)
    back = src.load()
    for got, want in zip(back.steps, trial.steps, strict=True):
        assert np.allclose(got.ee_pose, want.ee_pose, atol=1e-12)
        assert np.array_equal(got.joint_positions, want.joint_positions)
    assert src.report.pose_method == src.report.joint_method == {"exact"}


def test_each_image_keeps_its_stamp_and_a_capture_is_at_the_earliest(tmp_path):
    """Camera i stamps i ms after the trigger (within the 25 ms tolerance): each image
    keeps its own stamp, the step is at the earliest (camera 0's)."""

    def edit(topic, t, msg, t0):
        if topic.startswith("/pi_camera_") and not topic.startswith("/pi_camera_0/"):
            return [(t, _shifted(msg, int(topic.split("/")[1][-1]) * 1_000_000))]
        return [(t, msg)]

    trial = make_trial(n_steps=3, size=(8, 6), labels=False)
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "spread.bag", edit)
    for got, want in zip(open_trial(bag, RIG).steps(), trial.steps, strict=True):
        assert got.t_ns == want.t_ns
        assert [im.t_ns - want.t_ns for im in got.images] == [i * 1_000_000 for i in range(9)]


def test_the_clock_offset_is_the_cameras_against_the_farther_clock(tmp_path):
    """Cameras stamp 0.6 s ahead, tf 0.2 s ahead, the joints on time (receive delays
    -0.6, -0.2 and 0 s): the cameras' offset is taken against the clock it differs from
    more, the joints' (-0.6 s), and each delay is log time less stamp."""

    def edit(topic, t, msg, t0):
        if topic.startswith("/pi_camera_"):
            return [(t, _shifted(msg, 600_000_000))]
        if topic == "/tf":
            return [
                (t, replace(msg, transforms=[_shifted(ts, 200_000_000) for ts in msg.transforms]))
            ]
        return [(t, msg)]

    bag = _rewrite(write(tmp_path, "ros1", make_trial(n_steps=12, size=(8, 6), labels=False)),
                   tmp_path / "clocks.bag", edit)  # fmt: skip
    src = open_trial(bag, RIG)
    src.load()
    delays = src.report.stamp_delays_s
    assert delays["cameras"] == pytest.approx(-0.6) and delays["tf"] == pytest.approx(-0.2)
    assert delays["joint states"] == pytest.approx(0.0)
    assert src.report.clock_offset_s == pytest.approx(-0.6)


@pytest.mark.parametrize("how", ["empty", "absent"])
def test_labels_are_read_only_where_every_camera_has_them(tmp_path, how):
    """Camera 3's label topic holds no messages, or is not in the recording: the images
    are read without labels (before, an empty label topic dropped every capture, and the
    trial failed as having no complete capture), and an empty one is noted."""

    def edit(topic, t, msg, t0):
        return [] if topic == "/pi_camera_3/labels" else [(t, msg)]

    without = ("/pi_camera_3/labels",) if how == "absent" else ()
    trial = make_trial(n_steps=3)
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "l.bag", edit, without)
    src = open_trial(bag, RIG)
    back = src.load()
    assert len(back.steps) == 3 and all(s.ground_truth is None for s in back.steps)
    noted = "label topic(s) /pi_camera_3/labels hold no messages: labels not read"
    assert (noted in src.meta.get("notes", [])) == (how == "empty")
    assert open_trial(write(tmp_path, "ros1", trial, name="all"), RIG).load().steps[0].ground_truth


def test_a_recording_without_logged_values_has_no_unlogged_steps(tmp_path):
    """Steps without the controller's logged values are counted only where other steps of
    the trial have them: a recording that logs none (the real rig's naive runs, say) has
    none to miss."""
    trial = make_trial(n_steps=3, size=(8, 6), labels=False)
    for logged_at in ((), (0, 2)):
        steps = tuple(s if s.index in logged_at else replace(s, logged=None) for s in trial.steps)
        src = open_trial(
            write(tmp_path, "ros1", replace(trial, steps=steps), name=f"l{len(logged_at)}"), RIG
        )
        src.load()
        assert src.report.unlogged_steps == (1 if logged_at else 0)


def test_a_sync_tolerance_over_half_the_frame_period_is_noted_from_there():
    from mts_eval.importers.build import ImportReport

    def said(tolerance_s):
        return ImportReport(sync_tolerance_s=tolerance_s, frame_period_ns=50_000_000).check_notes()[
            "sync"
        ]

    assert said(0.025) == [] and said(0.0125) == []
    assert said(0.03) and "0.6 of the cameras' frame period (50.0 ms)" in said(0.03)[0]


def test_a_camera_topic_without_messages_is_not_chosen(tmp_path):
    """The raw image topics are in the recording but hold no messages (subscribed, never
    published); the compressed ones hold the images. Before, the raw topics were chosen
    (present for every camera) and every capture was lost; now the compressed ones are
    read, and where a camera has nothing else the error says its topic is empty."""
    trial = make_trial(n_steps=2, size=(8, 6), labels=False)
    raw = [(f"/pi_camera_{i}/rgb_image", "sensor_msgs/msg/Image") for i in range(9)]

    def keep(topic, t, msg, t0):
        return [(t, msg)]

    bag = _rewrite(write(tmp_path, "ros1", trial, compressed=True), tmp_path / "e.bag", keep,
                   empty=raw)  # fmt: skip
    src = open_trial(bag, RIG)
    assert src.camera_topics()[0] == "/pi_camera_0/image_raw/compressed"
    assert len(src.load().steps) == 2
    assert {c.name: c for c in doctor(bag, RIG)}["cameras"].status == "PASS"
    one = _rewrite(write(tmp_path, "ros1", trial, name="raw"), tmp_path / "one.bag", keep,
                   without=("/pi_camera_3/rgb_image",), empty=raw[3:4])  # fmt: skip
    with pytest.raises(MtsError, match=r"camera\(s\) \[3\] missing: .* with messages"):
        open_trial(one, RIG).camera_topics()


def test_a_recorded_geometry_that_is_not_the_rigs_is_noted(tmp_path):
    """A recording that names its array (the simulator's do) is replayed with it, not
    with the rig profile's: before, without a word; now the trial's notes say so."""
    geom = get_geometry("pyrep-grid")
    path = write_trial(
        tmp_path / "t.bag", "ros1", make_trial(n_steps=3), RIG, geom, {"geometry": "pyrep-grid"}
    )
    row = _replay_logged(path, tmp_path / "a")[1]
    assert row["array"] == "pyrep-grid:a=0.03,z=0.03"
    assert (
        "geometry pyrep-grid:a=0.03,z=0.03 as recorded, not rig harvey-2019's harvey-2019"
        in (row["notes"])
    )
    row = _replay_logged(write(tmp_path, "ros1", make_trial(n_steps=3)), tmp_path / "b")[1]
    assert "as recorded, not rig" not in str(row["notes"])


def test_logged_pixel_sizes_a_little_off_the_unfiltered_ones_are_filtered_ones(tmp_path):
    """Any difference between the logged and the unfiltered pixel sizes makes the logged
    ones the controller's (filtered): 5e-4 apart, p_0 and p_N are the unfiltered 0.3."""
    trial = make_trial(n_steps=3)
    raw = np.full(9, 0.3)
    steps = tuple(
        replace(s, logged=replace(s.logged, pixel_sizes=raw + 5e-4, pixel_sizes_unfiltered=raw))
        for s in trial.steps
    )
    path = write_trial(tmp_path / "t.bag", "ros1", replace(trial, steps=steps), RIG, GEOM, META)
    row = _replay_logged(path, tmp_path / "a")[1]
    assert row["p_0"] == row["p_N"] == 0.3 and row["p_source"].startswith("log, unfiltered")


@pytest.mark.parametrize("params", [None, {"eps": 1.5}])
def test_a_controllers_filtered_pixel_sizes_do_not_score_the_trial(tmp_path, params):
    """The authors' ROS controller logged ``pixel_sizes`` through its moving average (the
    first value of a camera is p / 5) and the measurement as ``pixel_sizes_unfiltered``.
    A view that never changed (p_ref 0.3 throughout) scored delta-A +24 points from the
    filtered values. Now the trial is scored on the unfiltered ones, and says so; the
    gradient and the stop still come from the controller's filtered values. Recorded
    params that do not say whether the controller filtered are no answer (they were
    taken as "not filtered", and the trial scored on p / 5)."""
    from mts_eval.method import moving_average

    trial = make_trial(n_steps=5)
    raw = np.linspace(0.2, 0.36, 9)
    raw[4] = 0.3
    filtered = moving_average(np.tile(raw, (5, 1)))
    steps = tuple(
        replace(
            s,
            logged=replace(s.logged, pixel_sizes=f, pixel_sizes_unfiltered=raw, p_ref=float(f[4])),
        )
        for s, f in zip(trial.steps, filtered, strict=True)
    )
    meta = META if params is None else {**META, "params": params}
    path = write_trial(tmp_path / "t.bag", "ros1", replace(trial, steps=steps), RIG, GEOM, meta)
    res, row = _replay_logged(path, tmp_path / "a", "--p-max", "0.25")
    assert row["stop_reason"] == "p_max" and row["steps"] == 4  # filtered p_ref 0.06 .. 0.3
    assert row["p_0"] == row["p_N"] == 0.3 and row["delta_area_pct"] == 0.0
    assert row["p_source"].startswith("log, unfiltered")
    assert "p_0, p_N, delta-A and f_N from the logged unfiltered" in row["notes"]
    assert "1 trial(s) scored on p from the log, unfiltered" in res.output
    steps_csv = pd.read_parquet(tmp_path / "a" / "steps.parquet")
    assert steps_csv["p_ref"].tolist() == pytest.approx(filtered[:, 4].tolist())
    assert steps_csv["p_ref_measured"].tolist() == [0.3] * 5
    from tests.test_view import read_rrd  # the viewer plots both

    rrd = tmp_path / "t.rrd"
    res = CliRunner().invoke(
        main, ["view", str(path), "--segmenter", "logged", "--p-max", "0.25", "--save", str(rrd)]
    )
    assert res.exit_code == 0, res.output
    assert len(read_rrd(rrd)[1]["/plots/p_ref_measured"]) == 5
    res = CliRunner().invoke(  # the logged p are filtered: the replay's filter is refused
        main,
        [
            "replay",
            str(path),
            "--segmenter",
            "logged",
            "--moving-average",
            "--out",
            str(tmp_path / "x"),
        ],
    )
    assert res.exit_code == 2 and "would filter p twice" in res.output


def test_image_p_of_a_noisy_simulation_is_said_to_lack_its_noise(tmp_path):
    """A simulated trial whose controller added N(0, sigma) to p, re-segmented from its
    images, is scored on p without that noise: the replay says so, and segmenter 'logged'
    (the p the controller used) does not."""
    meta = {**META, "params": {"sigma": 0.01, "moving_average": False}}  # a 3DMTS run
    path = write_trial(tmp_path / "n.bag", "ros1", make_trial(n_steps=3), RIG, GEOM, meta)
    res = CliRunner().invoke(main, ["replay", str(path), "--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    assert "scored on p from the images, without the N(0, 0.01) noise" in res.output
    row = pd.read_csv(tmp_path / "a" / "trials.csv").iloc[0]
    assert row["p_source"].startswith("images, without")
    res, row = _replay_logged(path, tmp_path / "b")
    assert row["p_source"] == "log" and "scored on p" not in res.output
    naive = write_trial(  # the naive loop measures p without noise
        tmp_path / "v.bag", "ros1", make_trial(n_steps=2), RIG, GEOM, {**meta, "method": "naive"}
    )
    res = CliRunner().invoke(main, ["replay", str(naive), "--out", str(tmp_path / "c")])
    assert res.exit_code == 0, res.output
    assert pd.read_csv(tmp_path / "c" / "trials.csv").iloc[0]["p_source"] == "images"


def _shifted(msg, dt_ns):
    """``msg`` with its header stamp moved by ``dt_ns`` (0 = no stamp at all)."""
    ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec + dt_ns
    stamp = replace(msg.header.stamp, sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    if dt_ns == 0:
        stamp = replace(msg.header.stamp, sec=0, nanosec=0)
    return replace(msg, header=replace(msg.header, stamp=stamp))


def test_cameras_on_a_clock_of_their_own_are_said(tmp_path):
    """Pi cameras stamp with their own clocks. Images stamped 0.6 s ahead of the robot's
    clock had their poses and joints looked up 0.6 s later: interpolated inside the
    recorded span, so nothing was said. The cameras' receive delay (log time less stamp)
    now stands beside tf's and the joints': 0.6 s apart, the replay warns, the notes say
    so and doctor WARNs. Joint states without any stamp are counted too."""

    def edit(topic, t, msg, t0):
        if topic.startswith("/pi_camera_"):
            return [(t, _shifted(msg, 600_000_000))]
        return [(t, _shifted(msg, 0) if topic == "/joint_states" else msg)]

    trial = make_trial(n_steps=40, size=(8, 6), labels=False)
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "clock.bag", edit)
    res = CliRunner().invoke(main, ["replay", str(bag), "--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "a" / "trials.csv").iloc[0]
    assert row["clock_offset_s"] == pytest.approx(-0.6)
    assert row["unstamped_messages"] == 40
    assert "the cameras' stamps are -0.6 s off the pose's or joints' clock" in row["notes"]
    assert "embedded-id: the cameras' stamps are -0.6 s off" in res.output
    assert "40 message(s) without a header stamp" in res.output
    checks = {c.name: c for c in doctor(bag, RIG)}
    assert checks["clocks"].status == "WARN" and "joint states 40" in checks["clocks"].detail
    plain = {c.name: c for c in doctor(write(tmp_path, "ros1", trial, name="p"), RIG)}
    assert plain["clocks"].status == "PASS"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ("{not json", "/mts/controller at t="),
        ("[1, 2]", "controller record must be a JSON object"),
        ('{"gradient": "up"}', "logged values that are not numbers"),
    ],
)
def test_a_malformed_controller_record_is_one_line(tmp_path, data, message):
    """The controller topic's JSON was parsed unguarded: a damaged record was a Python
    traceback, and a batch stopped there. Now it is the trial's one failure line."""

    def edit(topic, t, msg, t0):
        return [(t, replace(msg, data=data) if topic == "/mts/controller" else msg)]

    bag = _rewrite(write(tmp_path, "ros1", make_trial(n_steps=3)), tmp_path / "b.bag", edit)
    res = CliRunner().invoke(main, ["replay", str(bag), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit)  # no traceback
    assert f"failed: {bag}: " in res.output and message in res.output
    if data.startswith("{not"):
        assert "controller record is not JSON" in res.output


def test_a_topic_of_another_type_than_the_rig_reads_is_one_line(tmp_path):
    """A rig profile whose pose topic carries no pose (here the joint states, as a typo
    would give): reading ``msg.pose`` was an AttributeError traceback. Now it is one line
    naming the file, the topic, the time and the message type."""
    rig_file = tmp_path / "typo.toml"
    text = Path(RIG.source_file).read_text().replace('name = "harvey-2019"', 'name = "typo"')
    text = text.replace('source = "tf"', 'source = "topic"\ntopic = "/joint_states"')
    rig_file.write_text(text)
    bag = write(tmp_path, "ros1", make_trial(n_steps=2))
    with pytest.raises(
        MtsError, match=r"/joint_states at t=.* a sensor_msgs/msg/JointState is not"
    ):
        open_trial(bag, get_rig(str(rig_file))).load()
    res = CliRunner().invoke(
        main, ["replay", str(bag), "--rig", str(rig_file), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2 and "is not what the rig profile reads there" in res.output


def test_logged_values_are_the_nearest_and_late_ones_are_said(tmp_path):
    """Two /move_to_see_data messages in one capture's window: the later one replaced the
    earlier, silently. Now the one nearest the capture is used and the other counted.
    Values logged 0.3 s after their capture (the authors' ROS controller stamped them
    after the move) are matched to it, counted as late and said (notes, warning, doctor)."""

    def twice(topic, t, msg, t0):
        if topic != "/move_to_see_data":
            return [(t, msg)]
        later = replace(_shifted(msg, 20_000_000), pixel_sizes=msg.pixel_sizes * 2)
        return [(t, msg), (t + 20_000_000, later)]

    trial = make_trial(n_steps=3, size=(8, 6), labels=False)
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "twice.bag", twice)
    res, row = _replay_logged(bag, tmp_path / "a")
    steps = pd.read_parquet(tmp_path / "a" / "steps.parquet")
    assert steps["p_4"].tolist() == pytest.approx([s.logged.pixel_sizes[4] for s in trial.steps])
    assert row["extra_logged"] == 3 and "3 logged message(s) beside another" in res.output

    def late(topic, t, msg, t0):
        shift = 300_000_000 if topic == "/move_to_see_data" else 0
        return [(t + shift, _shifted(msg, shift) if shift else msg)]

    sparse = make_trial(n_steps=3, size=(8, 6), labels=False, dt_ns=500_000_000)
    bag = _rewrite(write(tmp_path, "ros1", sparse, name="s"), tmp_path / "late.bag", late)
    res, row = _replay_logged(bag, tmp_path / "b")
    assert row["logged_late_steps"] == 3 and "median 0.3 s" in row["notes"]
    assert "3 step(s) whose logged values came later than the rig's sync tolerance" in res.output
    check = {c.name: c for c in doctor(bag, RIG)}["logged-timing"]
    assert check.status == "WARN" and "median 300.0 ms" in check.detail


def test_logged_values_stamped_just_before_their_capture_are_its(tmp_path):
    """A capture's logged values may be stamped up to the sync tolerance (25 ms) before
    it: 10 ms early they are still that capture's (a window that began at the capture
    dropped them all, unsaid). Further back than the tolerance they belong to the
    capture before."""

    def early(shift):
        def edit(topic, t, msg, t0):
            if topic != "/move_to_see_data":
                return [(t, msg)]
            return [(t - shift, _shifted(msg, -shift))]

        return edit

    trial = make_trial(n_steps=3, size=(8, 6), labels=False)
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "early.bag", early(10_000_000))
    res, row = _replay_logged(bag, tmp_path / "a")
    steps = pd.read_parquet(tmp_path / "a" / "steps.parquet")
    assert steps["p_4"].tolist() == pytest.approx([s.logged.pixel_sizes[4] for s in trial.steps])
    assert (row["unlogged_steps"], row["extra_logged"]) == (0, 0), res.output
    edge = _rewrite(
        write(tmp_path, "ros1", trial, name="b"),
        tmp_path / "edge.bag",
        early(int(RIG.sync_tolerance * 1e9)),
    )
    res, row = _replay_logged(edge, tmp_path / "b")  # exactly the tolerance early: still its own
    steps = pd.read_parquet(tmp_path / "b" / "steps.parquet")
    assert steps["p_4"].tolist() == pytest.approx([s.logged.pixel_sizes[4] for s in trial.steps])
    assert row["extra_logged"] == 0, res.output
    src = open_trial(_rewrite(bag, tmp_path / "e2.bag", early(20_000_000)), RIG)
    steps = src.load().steps  # 30 ms early: each capture's values go to the one before
    assert [s.logged.pixel_sizes[4] for s in steps[:2]] == pytest.approx(
        [s.logged.pixel_sizes[4] for s in trial.steps[1:]]
    )
    assert steps[2].logged.pixel_sizes is None  # the last has only the controller's record


def test_a_sync_tolerance_wider_than_half_the_frame_period_is_said(tmp_path):
    """The authors' synchroniser had a slop of 0.4 s; as a rig's sync tolerance at 20 Hz,
    a capture camera 3 missed took camera 3's next image, and camera 3 stayed a capture
    behind for the rest of the trial, with nothing said. Now the synchroniser keeps camera
    3 in step (the capture it missed is dropped); where two cameras miss neighbouring
    captures their images can still pair, so the tolerance's share of the frame period is
    in trials.csv, the notes and a warning line, and doctor WARNs."""
    trial = make_trial(n_steps=4, size=(8, 6), labels=False)
    s = trial.steps[1]
    gap = replace(s, images=tuple(im for im in s.images if im.index != 3))
    bag = write(tmp_path, "ros1", replace(trial, steps=(trial.steps[0], gap, *trial.steps[2:])))
    rig_file = tmp_path / "slop.toml"
    text = Path(RIG.source_file).read_text().replace('name = "harvey-2019"', 'name = "slop"')
    rig_file.write_text(text.replace("sync_tolerance = 0.025", "sync_tolerance = 0.4"))
    back = open_trial(bag, get_rig(str(rig_file))).load()
    assert [s.t_ns for s in back.steps] == [trial.steps[k].t_ns for k in (0, 2, 3)]
    for got, want in zip(back.steps, (trial.steps[k] for k in (0, 2, 3)), strict=True):
        assert np.array_equal(got.image(3).rgb, want.image(3).rgb)  # in step
    res = CliRunner().invoke(
        main, ["replay", str(bag), "--rig", str(rig_file), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "o" / "trials.csv").iloc[0]
    assert row["sync_tolerance_share"] == pytest.approx(8.0)
    assert "embedded-id: the rig's sync tolerance is 8 of the cameras' frame period" in res.output
    assert "(0.4 s) is 8 of the cameras' frame period (50.0 ms): images of two" in row["notes"]
    check = {c.name: c for c in doctor(bag, get_rig(str(rig_file)))}["sync"]
    assert check.status == "WARN" and "8 of the cameras' frame period (50.0 ms)" in check.detail
    plain = {c.name: c for c in doctor(write(tmp_path, "ros1", trial, name="p"), RIG)}
    assert plain["sync"].status == "PASS"


def test_a_pose_published_twice_at_one_time_keeps_the_first_and_is_said(tmp_path):
    """Each /tf message is recorded again 1 ms later with the same stamp: at step 1 with
    the pose moved 1 cm, elsewhere unchanged. Both kept, the capture at that time took the
    first and a lookup just after it blended from the second; now the second is ignored, as
    tf2 does (TF_REPEATED_DATA), and one with another value is counted and said."""

    def twice(topic, t, msg, t0):
        if topic != "/tf":
            return [(t, msg)]
        shift = 0.01 if t == t0 + 50_000_000 else 0.0
        ts = msg.transforms[0]
        tr = replace(ts.transform.translation, x=ts.transform.translation.x + shift)
        moved = replace(ts, transform=replace(ts.transform, translation=tr))
        # a frame off the pose chain, repeated with another value each time: not counted
        hand = replace(ts, child_frame_id="gripper")
        off = replace(hand, transform=replace(hand.transform, translation=replace(tr, z=9.0)))
        return [
            (t, replace(msg, transforms=[ts, hand])),
            (t + 1_000_000, replace(msg, transforms=[moved, off])),
        ]

    trial = make_trial(n_steps=3, size=(8, 6), labels=False)
    assert trial.steps[1].t_ns - trial.steps[0].t_ns == 50_000_000
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "twice.bag", twice)
    for read, s in zip(open_trial(bag, RIG).steps(), trial.steps, strict=True):
        assert np.allclose(read.ee_pose, s.ee_pose, atol=1e-9)
    res = CliRunner().invoke(main, ["replay", str(bag), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "o" / "trials.csv").iloc[0]
    assert row["repeated_stamps"] == 1
    assert "1 tf (pose chain) or joint-state sample(s) at a time already held" in res.output
    check = {c.name: c for c in doctor(bag, RIG)}["pose-sync"]
    assert check.status == "WARN" and "the first kept (as tf2 does)" in check.detail


def test_a_static_transform_of_the_pose_chain_that_changes_is_said(tmp_path):
    """A /tf_static transform published again with another value (a calibration updated
    mid-recording) gave the captures read after it the new value, some captured before it
    too, unsaid. Now each capture takes the value published at or before its time, and a
    static edge of the pose chain that changes is noted, counted and said, and doctor's
    pose-sync WARNs. (The pose here is the reference camera's frame, whose edge from
    pi_camera_link is static; the new value is recorded 60 ms after the first, between
    captures 1 and 2.)"""

    def moved(topic, t, msg, t0):
        if topic != "/tf_static":
            return [(t, msg)]
        shifted = [
            replace(
                ts,
                transform=replace(
                    ts.transform,
                    translation=replace(
                        ts.transform.translation, x=ts.transform.translation.x + 0.002
                    ),
                ),
            )
            for ts in msg.transforms
        ]
        return [(t, msg), (t + 60_000_000, replace(msg, transforms=shifted))]

    rig_file = tmp_path / "ref.toml"
    text = Path(RIG.source_file).read_text().replace('name = "harvey-2019"', 'name = "ref"')
    rig_file.write_text(text.replace('child = "pi_camera_link"', 'child = "pi_camera_4"'))
    trial = make_trial(n_steps=4, size=(8, 6), labels=False)
    bag = _rewrite(write(tmp_path, "ros1", trial), tmp_path / "moved.bag", moved)
    read = [s.ee_pose[:3, 3] for s in open_trial(bag, get_rig(str(rig_file))).steps()]
    offsets_mm = [
        np.linalg.norm(r - s.ee_pose[:3, 3]) * 1e3 for r, s in zip(read, trial.steps, strict=True)
    ]
    assert offsets_mm == pytest.approx([0, 0, 2, 2], abs=1e-6)
    res = CliRunner().invoke(
        main, ["replay", str(bag), "--rig", str(rig_file), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "o" / "trials.csv").iloc[0]
    assert row["static_changes"] == 1
    assert "pi_camera_link -> pi_camera_4 published again at t=" in row["notes"]
    assert "moved by 2 mm and 0 deg: the captures from then on take the new value" in row["notes"]
    assert "1 static transform(s) of the pose chain published again" in res.output
    check = {c.name: c for c in doctor(bag, get_rig(str(rig_file)))}["pose-sync"]
    assert check.status == "WARN" and "published again" in check.detail
    plain = write(tmp_path, "ros1", trial, name="p")
    assert {c.name: c for c in doctor(plain, get_rig(str(rig_file)))}["pose-sync"].status == "PASS"


def _logged_p_as(trial, scale=1.0, nan_at=None):
    """``trial`` with its logged pixel sizes times ``scale``, NaN at step ``nan_at``."""
    steps = []
    for k, s in enumerate(trial.steps):
        p = s.logged.pixel_sizes * scale
        if k == nan_at:
            p = p.copy()
            p[2] = math.nan
        lv = replace(s.logged, pixel_sizes=p, pixel_sizes_unfiltered=p, p_ref=float(p[4]))
        steps.append(replace(s, logged=lv))
    return replace(trial, steps=tuple(steps))


@pytest.mark.parametrize(
    ("scale", "nan_at", "said"),
    [
        (100.0, None, "step 0: logged pixel size "),
        (1.0, 1, "step 1: logged pixel size nan of camera 2"),
    ],
)
def test_logged_pixel_sizes_that_are_not_shares_are_refused(tmp_path, scale, nan_at, said):
    """A controller that logged percentages (or a NaN) was scored as if they were p: a
    delta-A of thousands of percent, or a NaN f at that step, unsaid."""
    trial = _logged_p_as(make_trial(n_steps=3), scale, nan_at)
    path = write_trial(tmp_path / "t.bag", "ros1", trial, RIG, GEOM, META)
    args = ["replay", str(path), "--segmenter", "logged", "--out", str(tmp_path / "r")]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    line = next(x for x in res.output.splitlines() if x.startswith("failed:"))
    assert str(path) in line and said in line and "not a share of the image in [0, 1]" in line
    assert not (tmp_path / "r").exists()
    # an image segmenter scores the images; the log is only compared with
    args = ["replay", str(path), "--segmenter", "ground-truth", "--out", str(tmp_path / "g")]
    assert CliRunner().invoke(main, args).exit_code == 0


def test_an_authors_file_with_a_nan_p_or_a_zero_quaternion_is_refused(tmp_path):
    """A NaN ref_pixel_size scored p_0 (or p at that step) as NaN; a zero quaternion
    became a NaN rotation, reported as a NaN pose after a numpy warning; an empty
    ref_pixel_size ended in a traceback."""
    from scipy.io import savemat

    fields = authors_fields(make_trial(n_steps=3, labels=False))
    del fields["end_image"]  # every step then has a logged p_ref
    nan_p = {**fields, "ref_pixel_size": np.array([0.1, math.nan, 0.2])}
    zero_q = {**fields, "ee_pose": fields["ee_pose"].copy()}
    zero_q["ee_pose"][2, 3:] = 0
    no_p = {**fields, "ref_pixel_size": np.zeros(0)}  # a traceback (IndexError) before
    for name, doc, said in (
        ("no_p", no_p, "field 'ref_pixel_size' must hold one value per step, got shape (0,)"),
        ("nan_p", nan_p, "step 1: logged p_ref nan of camera 4 is not a share"),
        ("zero_q", zero_q, "step 2: ee_pose quaternion [0.0, 0.0, 0.0, 0.0] has no length"),
    ):
        savemat(tmp_path / f"{name}.mat", doc)
        args = ["replay", str(tmp_path / f"{name}.mat"), "--segmenter", "logged"]
        res = CliRunner().invoke(main, [*args, "--out", str(tmp_path / name)])
        assert res.exit_code == 2 and said in res.output and "Warning" not in res.output
    # a V-REP file's steps between its two images take p_ref from the log, whatever the
    # segmenter
    rgb = np.zeros((24, 32, 3), np.uint8)
    vrep = _vrep_fields(4, rgb, rgb)
    vrep["ref_pixel_size"] = np.array([0.05, 0.1, math.nan, 0.45])
    savemat(tmp_path / "vrep_sim_trial_0.mat", vrep)
    res = CliRunner().invoke(main, ["replay", str(tmp_path / "vrep_sim_trial_0.mat"),
                                    "--out", str(tmp_path / "v")])  # fmt: skip
    assert res.exit_code == 2 and "step 2: logged p_ref nan of camera 4" in res.output, res.output
    ok = tmp_path / "ok.mat"
    savemat(ok, fields)
    res = CliRunner().invoke(main, ["replay", str(ok), "--segmenter", "logged", "--out",
                                    str(tmp_path / "ok")])  # fmt: skip
    assert res.exit_code == 0, res.output


def test_a_step_without_a_logged_gradient_leaves_the_stop_undecided(tmp_path):
    """An authors' file whose gradient is NaN at step 3 (the steps take it from the log):
    every window holding it was NaN, so the eps rule first stopped at step 9, where with
    the missing norm at or below 7.1 it stops at 8: scored at 9, unsaid. Now censored."""
    from scipy.io import savemat

    fields = authors_fields(make_trial(n_steps=12, labels=False))
    for key in ("images", "end_image"):
        del fields[key]
    fields["ref_pixel_size"] = np.full(12, 0.1)
    norms = [10.0, 10.0, 10.0, math.nan] + [0.1] * 8
    fields["gradient"] = np.array([[0.0, 0.0, n] for n in norms])
    savemat(tmp_path / "trial.mat", fields)
    args = ["replay", str(tmp_path / "trial.mat"), "--segmenter", "logged", "--out"]
    res = CliRunner().invoke(main, [*args, str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "r" / "trials.csv").iloc[0]
    assert row["censored"] and row["stop_reason"] == "censored"
    assert "the stopping rule cannot decide at step 8" in row["notes"]
    fields["gradient"][3] = [0.0, 0.0, 10.0]  # known: it stops at 9, as before
    savemat(tmp_path / "known.mat", fields)
    args = ["replay", str(tmp_path / "known.mat"), "--segmenter", "logged", "--out"]
    res = CliRunner().invoke(main, [*args, str(tmp_path / "k")])
    row = pd.read_csv(tmp_path / "k" / "trials.csv").iloc[0]
    assert (row["stop_reason"], row["steps"], row["censored"]) == ("gradient", 9, False)


def _swap_stamps(src: Path, dst: Path, topic: str, k: int) -> None:
    """``src`` rewritten to ``dst`` with the header stamps of ``topic``'s messages k and
    k + 1 swapped, every log time kept: a stream whose stamps go back once."""
    from rosbags.rosbag1 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader(src) as r, Writer(dst) as w:
        conns = {
            c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in r.connections
        }
        msgs = [list(m) for m in r.messages()]
        a, b = [i for i, (c, _, _) in enumerate(msgs) if c.topic == topic][k : k + 2]
        ma, mb = (store.deserialize_ros1(msgs[i][2], msgs[i][0].msgtype) for i in (a, b))
        ma.header.stamp, mb.header.stamp = mb.header.stamp, ma.header.stamp
        for i, m in ((a, ma), (b, mb)):
            msgs[i][2] = store.serialize_ros1(m, msgs[i][0].msgtype)
        for c, t, raw in msgs:
            w.write(conns[c.id], t, bytes(raw))


def test_a_camera_whose_stamps_go_back_is_said(tmp_path):
    """A camera whose clock stepped back sent an image stamped before its previous one:
    the synchroniser, which takes each stream in time order, dropped a capture and said
    "capture at t=... dropped: no ;" (no camera named). Now the image is not used, the
    capture it belonged to is dropped naming the camera, and both are in the notes."""
    path = write(tmp_path, "ros1", make_trial(n_steps=6))
    swapped = tmp_path / "swapped.bag"
    _swap_stamps(path, swapped, "/pi_camera_3/rgb_image", 2)
    args = ["replay", str(swapped), "--segmenter", "logged", "--out"]
    res = CliRunner().invoke(main, [*args, str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    row = pd.read_csv(tmp_path / "r" / "trials.csv").iloc[0]
    assert (row["recorded_steps"], row["dropped_captures"]) == (4, 1)  # steps 0..4 of 6
    assert "/pi_camera_3/rgb_image stamped t=" in row["notes"]
    assert "(its stamps went back): not used" in row["notes"]
    sync = next(c for c in doctor(swapped, RIG) if c.name == "sync")
    assert sync.status == "WARN" and "its stamps went back" in sync.detail
    assert "dropped: no camera(s) [3]" in row["notes"]
    res = CliRunner().invoke(main, [*args, str(tmp_path / "s"), "--strict"])
    assert res.exit_code == 2 and "its stamps went back" in res.output
