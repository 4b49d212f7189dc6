"""Rig profiles: where a recording keeps each camera, the pose, joints and logged values.

A profile is a TOML file (built-ins in ``layout/rigs/``); ``get_rig`` takes a built-in
name or a path. Every topic field may use ``{i}`` for the camera index.
"""

from __future__ import annotations

import copy
import math
import string
import tomllib
from collections.abc import Container
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from mts_eval.errors import MtsError
from mts_eval.fileio import to_toml
from mts_eval.geometry import get_geometry, in_folder
from mts_eval.schema import check_fields

RIG_DIR = "layout/rigs"
TOPIC_FIELDS: tuple[str, ...] = ("joint_states", "logged_topic", "controller_topic", "trial_topic")
TOPIC_FIELDS += ("truth_topic", "label_topic", "depth_topic")
DEFAULT_BGR = ("8UC3",)  # OpenCV's order for an encoding that names none: read so, and said
SHIPPED_URDFS = {"ur5-lift": "robots/ur5_lift.urdf"}  # robots a profile may name, in mts_eval


@dataclass(frozen=True)
class RigProfile:
    """One rig's recording layout (see ``rigs/harvey-2019.toml`` for every field)."""

    name: str
    geometry: str
    n_cameras: int
    camera_topics: tuple[str, ...]
    about: str = ""
    bgr_encodings: tuple[str, ...] | None = None  # unset: DEFAULT_BGR, said where it is used
    rotate: int = 0
    sync_tolerance: float = 0.025
    steps: str = "captures"
    joint_states: str | None = None
    logged_topic: str | None = None
    controller_topic: str | None = None
    trial_topic: str | None = None
    truth_topic: str | None = None
    label_topic: str | None = None
    depth_topic: str | None = None
    msg_packages: tuple[str, ...] = ()
    msg_files: tuple[str, ...] = ()
    msg_dir: str | None = None  # folder of msg_files (default: the shipped definitions)
    urdf: str | None = None  # the rig's robot (default: the shipped UR5-on-lift)
    robot_frame: str = "camera_link"  # the URDF frame of the reference camera
    pose: dict[str, str] = field(default_factory=dict)
    source_file: str = ""

    def __post_init__(self) -> None:
        where = f"rig {self.name!r}"
        if self.rotate not in (0, 90, 180, 270):
            raise MtsError(f"{where}: rotate must be 0, 90, 180 or 270, got {self.rotate}")
        if self.steps not in ("captures", "logged"):
            raise MtsError(f"{where}: steps must be 'captures' or 'logged', got {self.steps!r}")
        src = self.pose.get("source")
        if src == "tf" and not {"parent", "child"} <= set(self.pose):
            raise MtsError(f"{where}: a tf pose source needs parent and child frames")
        if src == "topic" and "topic" not in self.pose:
            raise MtsError(f"{where}: a topic pose source needs topic")
        if src not in ("tf", "topic"):
            raise MtsError(f"{where}: pose source must be 'tf' or 'topic', got {src!r}")
        if not (math.isfinite(self.sync_tolerance) and self.sync_tolerance >= 0):
            raise MtsError(f"{where}: sync_tolerance must be >= 0 s, got {self.sync_tolerance}")
        self._check_topics(where)
        msg_dir = None if self.msg_dir is None else self.resolve(self.msg_dir)
        paths = {"urdf": self.urdf_path(), "msg_dir": msg_dir}
        for key, path in paths.items():
            if path is not None and not path.exists():
                raise MtsError(f"{where}: {key} {path} does not exist")
        n = get_geometry(self.geometry).n_cameras
        if n != self.n_cameras:
            raise MtsError(
                f"{where}: geometry {self.geometry!r} has {n} cameras, n_cameras is "
                f"{self.n_cameras}"
            )

    def _check_topics(self, where: str) -> None:
        """Topic fields may use ``{i}`` (the camera index) and no other field."""
        if not self.camera_topics:
            raise MtsError(f"{where}: camera_topics is empty")
        named = [("camera_topics", t) for t in self.camera_topics]
        named += [(k, getattr(self, k)) for k in TOPIC_FIELDS if getattr(self, k)]
        for key, topic in named:
            fields = {f for _, f, _, _ in string.Formatter().parse(topic) if f is not None}
            if fields - {"i"}:
                raise MtsError(
                    f"{where}: {key} {topic!r} uses {{{sorted(fields - {'i'})[0]}}}; "
                    "only {i} (the camera index) is filled in"
                )

    def resolve(self, name: str) -> Path:
        """A path the profile names: relative to the profile's own folder."""
        p = Path(name)
        return p if p.is_absolute() or not self.source_file else Path(self.source_file).parent / p

    @property
    def bgr(self) -> tuple[str, ...]:
        """The encodings whose bytes are read as BGR: the profile's, else DEFAULT_BGR."""
        return DEFAULT_BGR if self.bgr_encodings is None else self.bgr_encodings

    def urdf_path(self) -> Path | None:
        """The rig's robot: a shipped one by name (SHIPPED_URDFS), else a URDF file
        relative to the profile; None where the profile names none."""
        if self.urdf is None:
            return None
        if self.urdf in SHIPPED_URDFS:
            return Path(str(resources.files("mts_eval") / SHIPPED_URDFS[self.urdf]))
        return self.resolve(self.urdf)

    def camera_candidates(self, i: int) -> list[str]:
        """Topics that may carry camera i, in order of preference."""
        return [t.format(i=i) for t in self.camera_topics]

    def find_cameras(self, topics: Container[str]) -> tuple[dict[int, str], list[int]]:
        """Of a recording's ``topics``: the one carrying each camera, and the cameras with
        none. The first ``camera_topics`` pattern present for every camera is read for all
        of them, so that all are read alike (raw or compressed); where none is, each
        camera's first candidate present (``camera_sources`` then names the mix)."""
        for pattern in self.camera_topics:
            every = {i: pattern.format(i=i) for i in range(self.n_cameras)}
            if all(t in topics for t in every.values()):
                return every, []
        chosen, missing = {}, []
        for i in range(self.n_cameras):
            found = [t for t in self.camera_candidates(i) if t in topics]
            if found:
                chosen[i] = found[0]
            else:
                missing.append(i)
        return chosen, missing

    def camera_sources(self, chosen: dict[int, str]) -> dict[str, list[int]]:
        """The cameras read from each ``camera_topics`` pattern (``find_cameras``)."""
        by_pattern: dict[str, list[int]] = {}
        for i, t in sorted(chosen.items()):
            pattern = self.camera_topics[self.camera_candidates(i).index(t)]
            by_pattern.setdefault(pattern, []).append(i)
        return by_pattern

    @staticmethod
    def mixed_sources(sources: dict[str, list[int]]) -> str | None:
        """What is wrong when the cameras of a trial are read from more than one kind of
        topic (``camera_sources``), raw beside compressed say; None when all are alike."""
        if len(sources) < 2:
            return None
        said = ", ".join(f"{cams} from {pattern}" for pattern, cams in sources.items())
        return (
            f"cameras read from {len(sources)} kinds of topic ({said}; no one kind carries "
            "every camera): compression shifts p, and a shift in some cameras only biases "
            "the differences the gradient is made of"
        )

    @staticmethod
    def shared_topics(chosen: dict[int, str]) -> str | None:
        """What is wrong when several cameras read one topic (a ``camera_topics`` entry
        without ``{i}``): their images would be one camera's; None when each has its own."""
        by_topic: dict[str, list[int]] = {}
        for i, t in chosen.items():
            by_topic.setdefault(t, []).append(i)
        shared = next(((t, cams) for t, cams in by_topic.items() if len(cams) > 1), None)
        if shared is None:
            return None
        return f"cameras {shared[1]} all read {shared[0]} (a camera_topics entry without {{i}})"

    def topic(self, field_name: str, i: int | None = None) -> str | None:
        """A topic field, with ``{i}`` filled in when given."""
        t = getattr(self, field_name)
        return None if t is None else t.format(i=i) if i is not None else t

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@cache
def _builtin_paths() -> dict[str, Path]:
    folder = resources.files("mts_eval") / RIG_DIR
    return {Path(str(p)).stem: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def rig_names() -> list[str]:
    return sorted(_builtin_paths())


def load_rig(path: Path) -> RigProfile:
    """Read a rig profile TOML file."""
    try:
        doc = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise MtsError(f"rig profile {path}: {type(err).__name__}: {err}") from None
    check_fields(f"rig profile {path}", doc, RigProfile, skip=("source_file",))
    for key in ("camera_topics", "bgr_encodings", "msg_packages", "msg_files"):
        if key in doc:
            doc[key] = tuple(doc[key])
    if isinstance(doc.get("geometry"), str):  # a geometry file beside the profile
        doc["geometry"] = in_folder(doc["geometry"], Path(path).parent)
    try:
        return RigProfile(**doc, source_file=str(path))
    except MtsError as err:
        raise MtsError(f"rig profile {path}: {err}") from None


@cache
def _builtin_rig(path: Path) -> RigProfile:
    """A shipped profile, read and checked once (a replay asks for it once per trial)."""
    return load_rig(path)


def get_rig(name_or_path: str) -> RigProfile:
    """A built-in profile by name, or a profile file (read each time: it may change)."""
    builtin = _builtin_paths()
    if name_or_path in builtin:
        rig = copy.copy(_builtin_rig(builtin[name_or_path]))
        object.__setattr__(rig, "pose", dict(rig.pose))  # the caller's own, as if read anew
        return rig
    if name_or_path.endswith(".toml"):
        return load_rig(Path(name_or_path))
    raise MtsError(f"unknown rig {name_or_path!r}; known: {', '.join(builtin)} or a .toml file")


def msg_texts(rig: RigProfile) -> dict[str, str]:
    """The rig's custom message definitions, under every package name it lists."""
    folder: Any = resources.files("mts_eval") / "layout" / "msg"
    if rig.msg_dir is not None:
        folder = rig.resolve(rig.msg_dir)
    texts = {}
    for fname in rig.msg_files:
        if not (folder / fname).is_file():
            raise MtsError(f"rig {rig.name!r}: message definition {folder / fname} not found")
        text = (folder / fname).read_text()
        for pkg in rig.msg_packages:
            texts[f"{pkg}/msg/{Path(fname).stem}"] = text
    return texts


def rig_toml(rig: RigProfile) -> str:
    """The profile as TOML that ``load_rig`` reads back (unset optional fields left out)."""
    d = {k: v for k, v in rig.to_dict().items() if k not in ("source_file", "pose")}
    d = {k: v for k, v in d.items() if v is not None}
    return to_toml({**d, "pose": dict(rig.pose)}, f"rig {rig.name}")


TEMPLATE = """# mts-eval rig profile: where a recording keeps each camera, the pose, joints and
# logged values. Use it with --rig {name}.toml. Paths are relative to this file. Topics
# may use {{i}}, the camera index 0..n_cameras-1.

# --- required ---
name = "{name}"
geometry = "harvey-2019"       # the array: a preset (mts-eval geometry list) or a .toml file
n_cameras = 9                  # must equal the geometry's camera count
camera_topics = ["/pi_camera_{{i}}/rgb_image", "/pi_camera_{{i}}/image_raw/compressed"]
                               # candidates per camera, the first present wins

# --- optional (the defaults; uncomment to change) ---
# about = ""                   # one line shown by `mts-eval rig list`
# bgr_encodings = ["8UC3"]     # image encodings whose bytes are BGR, not RGB (unset: 8UC3
#                              #   is read as BGR, and said; [] reads it as RGB)
# rotate = 0                   # degrees (0, 90, 180, 270) applied to images before segmenting
# sync_tolerance = 0.025       # seconds: one image per camera per capture, spread at most this
# steps = "captures"           # or "logged": only captures the controller logged are steps
# joint_states = "/joint_states"          # sensor_msgs/JointState, for m(q)
# urdf = "robot.urdf"          # the rig's robot for m(q): a URDF file, or "ur5-lift" (the
#                              #   shipped UR5 on its lift, harvey-2019's: the default, said)
# robot_frame = "camera_link"  # the URDF frame of the reference camera
# logged_topic = "/move_to_see_data"      # move_to_see_msgs/moveToSee: logged p, gradient
# controller_topic = "/mts/controller"    # std_msgs/String JSON: gradient, pose_delta
# trial_topic = "/mts/trial"              # std_msgs/String JSON: trial metadata
# truth_topic = "/mts/ground_truth"       # std_msgs/String JSON: the true gradient (sim)
# label_topic = "/pi_camera_{{i}}/labels"  # mono8 ground-truth labels per camera
# depth_topic = "/realsense/depth/image_raw"  # naive depth: the simulator writes it; not read
# msg_packages = ["move_to_see_msgs"]     # package names of custom messages
# msg_files = ["moveToSee.msg"]           # their .msg files
# msg_dir = "msg"              # folder of msg_files (default: the shipped definitions)

# --- required: the reference camera's pose in the base frame ---
[pose]
source = "tf"                  # "tf" (parent, child) or "topic" (topic = a PoseStamped)
parent = "harvey_base_link"
child = "pi_camera_link"
"""


def rig_template(name: str) -> str:
    """A commented profile with every field: the required ones set (loadable as it is),
    the optional ones with their defaults, commented out."""
    return TEMPLATE.format(name=name)
