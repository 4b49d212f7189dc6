"""Simulator: deterministic recordings in the rig layout, and closed-loop behaviour."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.highlevel import AnyReader

from mts_eval.cli import main
from mts_eval.fileio import code_digest
from mts_eval.importers import expand_inputs, get_rig, open_trial
from mts_eval.importers.inspect import doctor
from mts_eval.model import LABEL_OCCLUDER, LABEL_TARGET
from mts_eval.sim import render as render_module
from mts_eval.sim.render import render, target_share
from mts_eval.sim.run import TrialSpec, simulate_trial
from mts_eval.sim.scene import make_scene


def spec(
    index=0,
    occluder=(0.0, 0.0),
    theta=0.0,
    seed=0,
    geometry="sphere:r=0.06,polar=30",
    r=0.06,
    sigma=0.0,
    p_max=0.4,
):
    return TrialSpec(
        index, (0.0, 0.0), occluder, theta, 1.0, 0.0, r, sigma, seed, geometry, p_max=p_max
    )


def test_renderer_labels_depth_and_determinism():
    from mts_eval.kinematics import HOME_Q, default_robot

    pose = default_robot().frame_pose(HOME_Q)
    scene = make_scene((0.0, 0.0), (0.0, 0.03), 45.0, seed=3)
    a = render(scene, pose, 224, 224, (60.0, 60.0), np.random.default_rng(1))
    b = render(scene, pose, 224, 224, (60.0, 60.0), np.random.default_rng(1))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    rgb, labels, depth = a
    target, leaf = labels == LABEL_TARGET, labels == LABEL_OCCLUDER
    assert target.any() and leaf.any()
    # the target is about 0.35 m away, the leaf 0.10 m nearer; red is red, the leaf green
    assert np.median(depth[target]) == pytest.approx(0.35 - 0.04, abs=0.03)
    assert np.median(depth[leaf]) == pytest.approx(0.25, abs=0.02)
    assert rgb[target][:, 0].mean() > 2 * rgb[target][:, 1].mean()
    assert rgb[leaf][:, 1].mean() > rgb[leaf][:, 0].mean()


def _looking_along_x(x: float = 0.0) -> np.ndarray:
    """A camera pose at (x, 0, 0) whose optical axis (+z) is the world's +x."""
    pose = np.eye(4)
    pose[:3, :3] = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    pose[0, 3] = x
    return pose


def test_renderer_centre_pixel_is_the_analytic_hit_and_shade():
    """The centre ray of an odd-sized image hits a sphere straight ahead at exactly its
    distance less its radius, and is shaded by the Lambert and highlight terms computed
    here; a leaf put in front takes the pixel at its own distance."""
    scene = make_scene((0.0, 0.0), None, 0.0, seed=4, image_noise=0.0)
    r = 0.04
    scene["target"].update(centre=[1.0, 0.0, 0.0], radii=[r, r, r])
    scene["stem"]["base"] = [5.0, 5.0, 5.0]  # out of view
    scene["background"]["x"] = 3.0
    rgb, labels, depth = render(scene, _looking_along_x(), 101, 101, (60.0, 60.0))
    assert labels[50, 50] == LABEL_TARGET
    assert depth[50, 50] == np.float32(1.0 - r)
    light = np.asarray(scene["light"]) / np.linalg.norm(scene["light"])
    normal = view = np.array([-1.0, 0.0, 0.0])
    half = (light + view) / np.linalg.norm(light + view)
    amb = scene["ambient"]
    shade = amb + (1 - amb) * np.clip(light @ normal, 0, 1)
    spec = 0.35 * np.clip(half @ normal, 0, 1) ** 40
    expected = np.rint((np.asarray(scene["target"]["colour"]) * shade + spec) * 255)
    np.testing.assert_array_equal(rgb[50, 50], np.clip(expected, 0, 255))
    scene["occluders"] = [
        {
            "centre": [0.7, 0.0, 0.0],
            "normal": [-1.0, 0.0, 0.0],
            "axes": [0.05, 0.02],
            "theta_deg": 30.0,
            "colour": [0.1, 0.5, 0.1],
        }
    ]
    _, labels, depth = render(scene, _looking_along_x(), 101, 101, (60.0, 60.0))
    assert labels[50, 50] == LABEL_OCCLUDER and depth[50, 50] == np.float32(0.7)
    hidden = render(scene, _looking_along_x(0.8), 101, 101, (60.0, 60.0))
    assert hidden[1][50, 50] == LABEL_TARGET  # a camera past the leaf sees the target


def _full_boxes(R, o, f, leaves, fx, fy, width, height):
    """Every primitive tested at every pixel (the renderer without its pixel boxes)."""
    return np.tile([0, width - 1, 0, height - 1], (2 + leaves.shape[0], 1)).astype(np.int64)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    distance=st.floats(0.01, 1.5),
    look=st.floats(0.0, 1.5),
    size=st.tuples(st.integers(8, 128), st.integers(8, 128)),
    fov=st.tuples(st.floats(20.0, 120.0), st.floats(20.0, 120.0)),
    extra_leaves=st.integers(0, 3),
)
def test_pixel_boxes_change_no_pixel(seed, distance, look, size, fov, extra_leaves):
    """A primitive is tested only at the pixels of its box (its bounding sphere's tangent
    cone): the images, labels, depths and target shares are those of testing every
    primitive at every pixel, for cameras near, far, inside a leaf's sphere and looking
    away, with leaves at any tilt."""
    rng = np.random.default_rng(seed)
    scene = make_scene(tuple(rng.uniform(-0.05, 0.05, 2)), (0.0, 0.02), 30.0, seed=seed)
    centre = np.asarray(scene["target"]["centre"])
    for _ in range(extra_leaves):
        scene["occluders"].append(
            {"centre": (centre + rng.normal(0, 0.06, 3)).tolist(),
             "normal": rng.normal(0, 1, 3).tolist(), "axes": [0.05, 0.02],
             "theta_deg": float(rng.uniform(0, 90)), "colour": [0.1, 0.5, 0.1]}
        )  # fmt: skip
    cam = centre + rng.normal(0, 1, 3) * distance
    z = centre - cam + rng.normal(0, look, 3)
    z /= np.linalg.norm(z)
    x = np.cross(rng.normal(0, 1, 3), z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = np.stack([x, np.cross(z, x), z], axis=1), cam
    culled = render(scene, pose, *size, fov, np.random.default_rng(seed))
    share = target_share(scene, pose, *size, fov)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(render_module, "_boxes", _full_boxes)
        full = render(scene, pose, *size, fov, np.random.default_rng(seed))
        assert target_share(scene, pose, *size, fov) == share
    for a, b in zip(culled, full, strict=True):
        np.testing.assert_array_equal(a, b)
    _assert_boxes_hold_their_surfaces(scene, pose, size, fov, rng)


def _assert_boxes_hold_their_surfaces(scene, pose, size, fov, rng):
    """Every point of a primitive's surface in front of the camera projects into that
    primitive's box less its pixel of margin (where the box does not end at the image's
    edge), so a box cut short by less than a pixel fails too."""
    from mts_eval.geometry import focal_lengths
    from mts_eval.sim.render import _camera

    R, o, _, _, box, f, leaves = _camera(scene, pose, *size, fov)
    phi = rng.uniform(0, 2 * np.pi, 400)
    ring = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    unit = rng.normal(size=(400, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    surfaces = [f[0:3] + unit * f[3:6]]  # the target ellipsoid
    height = rng.uniform(0, 1, (400, 1)) * f[13]
    surfaces.append(f[9:12] + np.hstack([ring * f[12], height]))  # the stem
    for L in leaves:  # each leaf's rim
        surfaces.append(L[0:3] + ring[:, :1] * L[12] * L[6:9] + ring[:, 1:] * L[13] * L[9:12])
    focal = focal_lengths(size, fov)
    for j, points in enumerate(surfaces):
        cam = (points - np.asarray(o)) @ R  # each point in the camera frame
        cam = cam[cam[:, 2] > 1e-9]
        for axis in (0, 1):
            x = cam[:, axis] / cam[:, 2] * focal[axis] + size[axis] / 2 - 0.5
            first, last = box[j, 2 * axis], box[j, 2 * axis + 1]
            assert first == 0 or (x >= first + 1).all(), (j, axis)
            assert last == size[axis] - 1 or (x <= last - 1).all(), (j, axis)


def test_pixel_boxes_leave_out_what_a_primitive_cannot_cover():
    """The boxes do cull: from the home pose the target's box is a small part of the
    image, and a primitive behind the camera's image side keeps the whole image."""
    from mts_eval.kinematics import HOME_Q, default_robot
    from mts_eval.sim.render import _camera

    pose = default_robot().frame_pose(HOME_Q)
    scene = make_scene((0.0, 0.0), (0.0, 0.03), 45.0, seed=1)
    box = _camera(scene, pose, 224, 224, (60.0, 60.0))[4]
    width, height = box[0, 1] - box[0, 0] + 1, box[0, 3] - box[0, 2] + 1
    assert 0 < width * height < 0.1 * 224 * 224
    behind = np.array(pose)
    behind[:3, 3] = scene["target"]["centre"]  # the camera inside the target's sphere
    assert (_camera(scene, behind, 224, 224, (60.0, 60.0))[4][0] == [0, 223, 0, 223]).all()


def _single_view(direction, p_max=0.4, k_max=30, pitch_roll=(None, None), target=(0.0, 0.0)):
    """The single-view loop in this process, with an estimator that always gives
    ``direction`` (array frame) and ``pitch_roll`` (None: the mask's centroid centres),
    on a scene whose target is offset by ``target`` (y, z)."""
    from mts_eval.estimators import Estimate
    from mts_eval.geometry import get_geometry
    from mts_eval.kinematics import HOME_Q, default_robot
    from mts_eval.segment import get_segmenter
    from mts_eval.sim.controllers import ControllerParams, SimRig, run_single_view

    class Fixed:
        spec = "fixed"

        def estimate(self, rgb):
            return Estimate(np.asarray(direction, float), *pitch_roll)

    robot = default_robot()
    scene = make_scene(target, None, 0.0, seed=2)
    rig = SimRig(scene, get_geometry("harvey-2019"), robot, get_segmenter("ground-truth"), 2)
    params = ControllerParams(p_max=p_max, k_max=k_max, truth_h=0.0)
    return run_single_view(rig, robot.frame_pose(HOME_Q), HOME_Q.copy(), 0, params, Fixed())


def test_the_single_view_loop_stops_by_its_own_rules():
    """Toward the target (+z, the optical axis) p_ref rises until p_max; away from it p_ref
    falls and the loop stops when it has not passed its best for 5 steps; no direction
    stops it at once; a step limit stops it at k_max. Each step logs the direction it
    moved along, and the final step moves no more."""
    steps, reason = _single_view([0.0, 0.0, 1.0], p_max=0.2)
    p = [s.logged.p_ref for s in steps]
    assert reason == "p_max" and p[-1] >= 0.2 > p[-2] and np.all(np.diff(p) > 0)
    assert all(np.array_equal(s.logged.gradient, [0, 0, 1]) for s in steps)
    assert not np.any(steps[-1].logged.pose_delta) and np.any(steps[0].logged.pose_delta)
    steps, reason = _single_view([0.0, 0.0, -1.0])
    assert reason == "no_gain" and len(steps) == 6  # step 0 is the best, 5 more did not pass it
    steps, reason = _single_view([0.0, 0.0, 0.0])
    assert reason == "no_direction" and len(steps) == 1
    steps, reason = _single_view([0.0, 0.0, 1.0], p_max=1.0, k_max=3)
    assert reason == "k_max" and len(steps) == 4
    # a target never in view: p_ref 0 equals its best and does not pass it
    steps, reason = _single_view([1.0, 0.0, 0.0], target=(2.0, 0.0))
    assert reason == "no_gain" and len(steps) == 6
    assert all(s.logged.p_ref == 0 for s in steps)


def test_a_pitch_or_roll_not_finite_stops_the_single_view_loop_with_one_line():
    """An estimator's NaN pitch went into the centring move, and the trial ended
    'unreachable' as if the arm could not go there."""
    from mts_eval.errors import MtsError

    with pytest.raises(MtsError, match=r"fixed: step 0: pitch nan, roll 0: not finite"):
        _single_view([0.0, 0.0, 1.0], pitch_roll=(float("nan"), 0.0))


@given(
    target=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
    offset=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
    theta=st.floats(-180, 180),
)
def test_an_orbiting_leaf_turns_with_its_offset(target, offset, theta):
    """occluder_orbit turns the leaf's offset from the target as leaf_frame turns its
    axes: the offset keeps its length and its angle to the leaf's major axis."""
    from mts_eval.model import leaf_frame
    from mts_eval.sim.run import orbit

    occ = (target[0] + offset[0], target[1] + offset[1])
    turned = np.subtract(orbit(target, occ, theta), target)
    assert np.hypot(*turned) == pytest.approx(np.hypot(*offset), abs=1e-12)

    def major(th):  # the leaf's major axis in (y, z)
        return leaf_frame({"normal": [-1.0, 0.0, 0.0], "theta_deg": th})[1][1:]

    def cross(a, b):
        return a[0] * b[1] - a[1] * b[0]

    assert cross(major(theta), turned) == pytest.approx(cross(major(0.0), offset), abs=1e-12)
    assert np.dot(major(theta), turned) == pytest.approx(np.dot(major(0.0), offset), abs=1e-12)


@pytest.mark.parametrize("kind", ["cycled", "factorial", "random"])
def test_every_kind_of_grid_orbits_and_jitters_its_leaf(kind):
    """occluder_orbit and jitter were read only by cycled grids: a factorial or random
    grid that set them ran without, unsaid."""
    from mts_eval.sim.run import grid_specs, load_grid, orbit

    base = {**load_grid("real"), "occluder_orbit": False, "jitter": 0.0}
    base |= {"target_y": [0.01, -0.01], "target_z": [0.02]}  # off the nominal point
    if kind == "factorial":
        base["factorial"] = True
    if kind == "random":
        base |= {"random": True, "theta": [-90.0, 90.0], "occluder_z": [0.02, 0.04]}
        base |= {"target_y": [-0.01, 0.01], "target_z": [-0.01, 0.01], "occluder_y": [0.0, 0.01]}
    plain = grid_specs(base, 8, 3)
    turned = grid_specs({**base, "occluder_orbit": True}, 8, 3)
    for a, b in zip(plain, turned, strict=True):
        assert a.theta == b.theta and a.target_yz == b.target_yz
        assert b.occluder_yz == pytest.approx(orbit(a.target_yz, a.occluder_yz, a.theta))
    jittered = grid_specs({**base, "jitter": 0.01}, 8, 3)
    assert all(a.target_yz != b.target_yz for a, b in zip(plain, jittered, strict=True))
    assert all(a.occluder_yz != b.occluder_yz for a, b in zip(plain, jittered, strict=True))
    relative = grid_specs({**base, "occluder_relative": True}, 8, 3)  # random ignored it
    for a, b in zip(plain, relative, strict=True):
        assert b.occluder_yz == pytest.approx(np.add(a.occluder_yz, a.target_yz))


def test_a_grids_trials_are_seeded_draws_each_with_its_own_seed():
    """Trial j is seeded base seed + j. A cycled grid draws its positions without
    replacement in a seeded order; a factorial grid asked for fewer trials than it has
    runs a seeded subset of them, not the first ones (which share a condition)."""
    from mts_eval.sim.run import grid_specs, load_grid

    cycled = load_grid("table2")
    a, b = grid_specs(cycled, 20, 0), grid_specs(cycled, 20, 1)
    assert [s.seed for s in a] == list(range(20)) and [s.seed for s in b] == list(range(1, 21))
    where = [[(s.target_yz, s.occluder_yz) for s in specs] for specs in (a, b)]
    assert where[0] != where[1] and len(set(where[0])) == 20  # 81 positions: none twice
    vrep = load_grid("authors-vrep")
    first = grid_specs(vrep, 25, 0)
    conditions = {(s.theta, s.w1, s.r, s.sigma) for s in first}
    assert len(conditions) > 15  # the first 25 runs of the product share 3 conditions
    assert [s.condition() for s in grid_specs(vrep, 25, 1)] != [s.condition() for s in first]


def test_the_real_grid_has_eight_occlusions_and_shows_the_target_in_each():
    """The real grid's leaf turned only in its plane, where an ellipse at theta and at
    theta + 180 is the same leaf: four occlusions, each twice, and at +-90 the target all
    but hidden. Its leaf now turns about the target."""
    from mts_eval.kinematics import HOME_Q, default_robot
    from mts_eval.sim.run import grid_specs, load_grid

    grid = {**load_grid("real"), "jitter": 0.0}
    pose = default_robot().frame_pose(HOME_Q)
    shown = {}
    for s in grid_specs(grid, 8, 0):
        scene = make_scene(s.target_yz, s.occluder_yz, s.theta, seed=0)
        shown[s.theta] = render(scene, pose, 112, 112, (62.2, 48.8))[1] == LABEL_TARGET
    assert sorted(shown) == [-135, -90, -45, 0, 45, 90, 135, 180]
    assert min(m.mean() for m in shown.values()) > 0.005
    for theta in (-135, -90, -45, 0):
        assert not np.array_equal(shown[theta], shown[theta + 180])
    upper = {t: m[:56].sum() / m.sum() for t, m in shown.items()}  # image row 0 is up
    assert upper[0] < 0.2 and upper[180] > 0.8  # a leaf over the upper half, the lower


def test_no_occluder_3dmts_raises_p_and_stops_on_p_max():
    trial, meta = simulate_trial(spec(occluder=None, geometry="harvey-2019"), "3dmts")
    p = [s.logged.p_ref for s in trial.steps]
    assert meta["stop_reason"] == "p_max" and p[-1] >= 0.4 > p[0]
    assert p[-1] > 5 * p[0]


@pytest.mark.slow
def test_half_covering_leaf_3dmts_beats_naive_on_most_seeds():
    wins = 0
    for seed in range(5):
        # a leaf over the target's upper half: its centre 3 cm above the target's
        s = spec(occluder=(0.0, 0.03), seed=seed)
        t3, _ = simulate_trial(s, "3dmts")
        tn, _ = simulate_trial(s, "naive")
        scene = make_scene(s.target_yz, s.occluder_yz, s.theta, seed=seed)
        assert scene["occluders"]
        wins += t3.steps[-1].logged.p_ref > tn.steps[-1].logged.p_ref
    assert wins >= 4


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap", "ros2-sqlite3", "mcap"])
def test_simulate_cli_writes_rig_layout_deterministically(tmp_path, fmt):
    runner = CliRunner()
    args = ["--grid", "real", "--trials", "1", "--format", fmt, "--seed", "7"]
    for name in ("a", "b"):
        res = runner.invoke(main, ["simulate", str(tmp_path / name), *args])
        assert res.exit_code == 0, res.output
    # its means are the closed loop's, and it says with what p was measured
    assert "p as the controllers measured it (ground-truth;" in res.output
    inputs = expand_inputs([str(tmp_path / "a")])
    assert sorted(i.overrides["method"] for i in inputs) == ["3dmts", "naive"]
    for inp in inputs:
        rel = inp.path.relative_to(tmp_path / "a")
        twin = tmp_path / "b" / rel
        files = sorted(inp.path.rglob("*")) if inp.path.is_dir() else [inp.path]
        for f in files:
            g = twin / f.relative_to(inp.path) if inp.path.is_dir() else twin
            assert f.read_bytes() == g.read_bytes(), f
        with AnyReader([inp.path]) as reader:  # plain rosbags reads it
            topics = {c.topic for c in reader.connections}
            depth_topic = get_rig("harvey-2019").depth_topic
            depth = [c for c in reader.connections if c.topic == depth_topic]
            # the naive run's depth was rendered from the reference camera: its frame
            frames = {
                reader.deserialize(r, c.msgtype).header.frame_id
                for c, _, r in (reader.messages(depth) if depth else ())
            }
        assert frames == ({"/pi_camera_4"} if inp.overrides["method"] == "naive" else set())
        assert {f"/pi_camera_{i}/rgb_image" for i in range(9)} <= topics
        assert {"/tf", "/tf_static", "/joint_states", "/move_to_see_data"} <= topics
        checks = doctor(inp.path, get_rig("harvey-2019"))
        assert all(c.status in ("PASS", "INFO") for c in checks), checks
        source = open_trial(inp.path, get_rig("harvey-2019"), inp.overrides)
        assert source.meta["simulator_code"] == code_digest()  # which code simulated it
        trial = source.load()
        assert trial.steps[0].ground_truth.scene["target"]
    again = runner.invoke(main, ["simulate", str(tmp_path / "a"), *args])
    assert again.exit_code == 2 and "exists" in again.output


def test_an_array_given_to_simulate_is_the_condition_r_and_has_nine_cameras(tmp_path):
    """simulate --geometry kept the grid's condition r for an array without a radius: a
    pyrep grid was recorded as r = 0.048 (harvey-2019's). Now r is the array's radius,
    the grid's for its own array (a subset), else the largest camera offset; an array of
    another camera count than the layout's nine is refused before anything is written
    (it wrote recordings no replay could read)."""
    from mts_eval.sim.run import _with_array, grid_specs, load_grid

    def _condition_r(array, spec):
        return _with_array([spec], array)[0].r

    spec = grid_specs(load_grid("real"), 1, 0)[0]
    assert _condition_r("harvey-2019:cameras=plus", spec) == spec.r == 0.048
    assert _condition_r("sphere:r=0.06", spec) == 0.06
    assert _condition_r("pyrep-grid:a=0.03,z=0.03", spec) == 0.052  # sqrt(3) 0.03
    five = tmp_path / "five.toml"
    five.write_text(
        "reference_index = 0\nimage_size = [224, 224]\nfov_deg = [60, 60]\n"
        "offsets = [[0,0,0],[0.03,0,0.01],[0,0.03,0.01],"
        "[-0.03,0,0.01],[0,-0.03,0.01]]\n"
    )
    out = tmp_path / "sim"
    res = CliRunner().invoke(main, ["simulate", str(out), "--trials", "1", "--geometry", str(five)])
    assert res.exit_code == 2 and not out.exists()
    assert "has 5 cameras; the simulator records the harvey-2019 layout of 9" in res.output


def _grid9_toml(path, name, a):
    rows = [[r * a, c * a, 0.01 * (abs(r) + abs(c))] for r in (-1, 0, 1) for c in (-1, 0, 1)]
    path.write_text(
        f'name = "{name}"\nreference_index = 4\nimage_size = [224, 224]\nfov_deg = [60, 60]\n'
        f"offsets = {rows}\n"
    )
    return path


def test_an_array_file_is_recorded_with_the_trial_and_read_beside_a_rig(tmp_path, monkeypatch):
    """simulate --geometry arr.toml recorded the file's name as given, which a later
    replay read from the folder it ran in: from elsewhere it failed, and beside another
    arr.toml it took that array, unsaid. Now the trial records the file's fields. A rig
    profile's geometry file is read beside the profile (as its other paths are), not
    from the folder a command runs in."""
    from mts_eval.replay import trial_geometry

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _grid9_toml(tmp_path / "a" / "arr.toml", "mine", 0.03)
    _grid9_toml(tmp_path / "b" / "arr.toml", "other", 0.05)
    monkeypatch.chdir(tmp_path / "a")
    args = ["simulate", "sim", "--trials", "1", "--method", "3dmts", "--geometry", "arr.toml"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    monkeypatch.chdir(tmp_path / "b")
    src = open_trial(
        next((tmp_path / "a" / "sim" / "recordings").iterdir()), get_rig("harvey-2019")
    )
    g = trial_geometry(src.meta, src.rig)
    assert g.name == "mine" and g.offsets[0][0] == pytest.approx(-0.03)
    rig = tmp_path / "a" / "rig.toml"
    text = Path(get_rig("harvey-2019").source_file).read_text()
    rig.write_text(text.replace('geometry = "harvey-2019"', 'geometry = "arr.toml"'))
    assert get_rig(str(rig)).geometry == str(tmp_path / "a" / "arr.toml")


def test_measured_p_adds_noise_as_each_noise_model_says():
    """sigma's noise on p: clipped to [0, 1] (the default), or the authors' way, not
    clipped and not added at all when the reference camera sees nothing (p_ref = 0)."""
    from mts_eval.sim.controllers import ControllerParams, measured_p

    p = np.array([0.0, 0.001, 0.5, 0.999, 0.3])
    clipped = measured_p(p, ControllerParams(sigma=0.05), 4, np.random.default_rng(0))
    assert ((clipped >= 0) & (clipped <= 1)).all() and not np.array_equal(clipped, p)
    authors = ControllerParams(sigma=0.05, noise="authors")
    noisy = measured_p(p, authors, 4, np.random.default_rng(0))
    assert (noisy < 0).any() and (noisy > 1).any()  # unclipped (this seed's draws)
    blind = np.array([0.2, 0.1, 0.0, 0.3, 0.0])  # p_ref = 0: the authors added none
    assert np.array_equal(measured_p(blind, authors, 4, np.random.default_rng(0)), blind)
    assert measured_p(p, ControllerParams(sigma=0.0), 4, np.random.default_rng(0)) is p


class _Fenced:
    """The default robot, whose IK fails beyond ``reach`` metres from where the camera
    started, or after ``solves`` solves."""

    def __init__(self, reach=np.inf, solves=np.inf):
        from mts_eval.kinematics import HOME_Q, default_robot

        self.robot, self.reach, self.solves = default_robot(), reach, solves
        self.start = self.robot.frame_pose(HOME_Q)[:3, 3]

    def __getattr__(self, name):
        return getattr(self.robot, name)

    def ik(self, target, q0, **kw):
        res = self.robot.ik(target, q0, **kw)
        self.solves -= 1
        fenced = np.linalg.norm(target[:3, 3] - self.start) > self.reach or self.solves < 0
        return replace(res, converged=False) if fenced else res


def _closed_loop(method="3dmts", robot=None, **params):
    """A run of a few steps on a target off the optical axis (below and to the side, so
    that both centring angles are not 0), on harvey-2019 (whose focal lengths differ)."""
    from mts_eval.geometry import get_geometry
    from mts_eval.kinematics import HOME_Q
    from mts_eval.segment import get_segmenter
    from mts_eval.sim.controllers import ControllerParams, SimRig, run_3dmts, run_naive

    robot = robot or _Fenced()
    geom = get_geometry("harvey-2019")
    scene = make_scene((0.03, -0.04), None, 0.0, seed=3)
    rig = SimRig(scene, geom, robot, get_segmenter("ground-truth"), 3)
    loop = ControllerParams(truth_h=0.0, **{"k_max": 3, "p_max": 1.0, **params})
    run = run_3dmts if method == "3dmts" else run_naive
    return run(rig, robot.frame_pose(HOME_Q), HOME_Q.copy(), 0, loop), geom


@pytest.mark.parametrize("centring", ["full", "half"])
def test_the_loop_turns_by_the_centring_angles_it_measured(centring):
    """Between steps 0 and 1 the camera turns by R_y(d_roll) R_x(-d_pitch) of the target's
    centroid at step 0, both angles halved with the authors' half centring."""
    from mts_eval.method import centring_angles

    (steps, _), geom = _closed_loop(centring=centring)
    lv = steps[0].logged
    centroid = (lv.centre_x[geom.ref_index], lv.centre_y[geom.ref_index])
    d_roll, d_pitch = centring_angles(centroid, geom.image_size, geom.fov_deg, 0.01)
    assert abs(d_roll) > 0.02 and abs(d_pitch) > 0.02
    share = 0.5 if centring == "half" else 1.0
    a, b = share * d_roll, -share * d_pitch
    r_y = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    r_x = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    turn = steps[0].ee_pose[:3, :3].T @ steps[1].ee_pose[:3, :3]
    np.testing.assert_allclose(turn, r_y @ r_x, atol=1e-5)


@pytest.mark.parametrize("final_move", [False, True])
def test_the_step_that_stops_logs_a_move_only_when_one_follows(final_move):
    """k_max 2 stops at step 2: without the authors' final move it logs no move and is
    the last step; with it, step 2 logs the move it made and step 3, the last, none."""
    (steps, reason), _ = _closed_loop(k_max=2, final_move=final_move)
    deltas = [np.linalg.norm(s.logged.pose_delta) for s in steps]
    assert reason == "k_max" and len(steps) == (4 if final_move else 3)
    assert all(d > 0 for d in deltas[: 3 if final_move else 2]) and deltas[-1] == 0


def test_a_filtering_controller_logs_both_p_as_the_rig_does():
    """With the moving average the controller logs the filtered p as pixel_sizes (its
    first value p / 5) and the measurement as pixel_sizes_unfiltered."""
    (steps, _), _ = _closed_loop(moving_average=True)
    first = steps[0].logged
    assert np.all(first.pixel_sizes_unfiltered > 0)
    np.testing.assert_allclose(first.pixel_sizes, first.pixel_sizes_unfiltered / 5)
    second = steps[1].logged
    np.testing.assert_allclose(
        second.pixel_sizes, (first.pixel_sizes_unfiltered + second.pixel_sizes_unfiltered) / 5
    )


def test_a_final_move_out_of_reach_keeps_the_stops_reason():
    """The move after the stop that the arm cannot make ends the run with the reason of
    the stop; a move out of reach before any stop ends it unreachable."""
    (steps, reason), _ = _closed_loop(k_max=1, final_move=True, robot=_Fenced(solves=1))
    assert (reason, len(steps)) == ("k_max", 2)
    (steps, reason), _ = _closed_loop(k_max=5, robot=_Fenced(solves=1))
    assert (reason, len(steps)) == ("unreachable", 2)


def test_the_naive_move_goes_to_the_depth_of_the_target_centroid():
    """The authors' naive move (to (x, y, z - 0.15) of the target's 3-D point): the point
    lies on the ray through the reference camera's target centroid, at the depth image's
    value at that pixel (focal lengths 185.7 and 246.9 px: each axis its own)."""
    from mts_eval.segment import get_segmenter

    (steps, reason), geom = _closed_loop("naive", naive_move="axis")
    ref = geom.ref_index
    start = steps[0]
    seg = get_segmenter("ground-truth").segment(
        start.image(ref).rgb, start.ground_truth.labels[ref]
    )
    (cx, cy), (w, h), (fx, fy) = seg.centroid, geom.image_size, geom.focal_px
    x, y, z = steps[1].logged.pose_delta + np.array([0.0, 0.0, 0.15])
    assert reason == "moved" and abs(cx - w / 2) > 10 and abs(cy - h / 2) > 10
    assert z == pytest.approx(float(start.image(ref).depth[int(cy), int(cx)]), abs=1e-12)
    assert (fx * x / z + w / 2, fy * y / z + h / 2) == pytest.approx((cx, cy), abs=1e-9)


def test_a_naive_move_out_of_reach_is_shortened_by_quarters():
    """Where the whole move is out of reach, the arm moves the longest of 3/4, 1/2 and
    1/4 of it that it can, and the reason says so."""
    (steps, _), _ = _closed_loop("naive")
    move = steps[1].logged.pose_delta
    fence = _Fenced(reach=0.8 * np.linalg.norm(move))
    (steps, reason), _ = _closed_loop("naive", robot=fence)
    assert reason == "moved 75% (workspace)"
    np.testing.assert_allclose(steps[1].logged.pose_delta, 0.75 * move)


def test_the_stand_off_move_stops_short_along_the_ray_and_never_backs_off():
    from mts_eval.sim.controllers import ControllerParams, naive_move

    params = ControllerParams(standoff=0.15)
    np.testing.assert_allclose(naive_move(np.array([0.3, 0.0, 0.4]), params), [0.21, 0.0, 0.28])
    assert not np.any(naive_move(np.array([0.0, 0.06, 0.08]), params))  # 0.1 m: nearer


def test_the_simulated_trials_p_and_f_n_are_the_measured_ones_at_the_reference():
    """p_0, p_N and f_N of a simulated trial: the measured p of the reference camera
    (before a moving average), and m of the reference camera."""
    from mts_eval.model import LoggedValues
    from mts_eval.sim.controllers import ControllerParams, final_objective, measured_p_ref
    from tests.trials import make_trial

    step = make_trial(n_steps=1).steps[0]
    unfiltered = np.linspace(0.1, 0.9, 9)
    m = np.linspace(0.01, 0.09, 9)
    lv = LoggedValues(
        pixel_sizes=unfiltered / 5, pixel_sizes_unfiltered=unfiltered, p_ref=0.1,
        manipulability=m,
    )  # fmt: skip
    step = replace(step, logged=lv)
    assert measured_p_ref(step, 4) == pytest.approx(0.5)
    assert measured_p_ref(replace(step, logged=replace(lv, pixel_sizes_unfiltered=None)), 4) == 0.1
    f_n = final_objective([step], ControllerParams(w1=0.8, w2=0.2), 4)
    assert f_n == pytest.approx(0.8 * 0.5 + 0.2 * 0.05)
