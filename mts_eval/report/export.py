"""Training data for single-view estimators (Deep-3DMTS): one example per replayed step,
the reference camera's image with the array's targets, split by scene.

Formats: Parquet that Hugging Face ``datasets`` loads with its Image feature
(``data/<split>.parquet``), and the authors' .mat training-set layout
(``MTSdataset.mat``: ``Xtrain`` H x W x 3 x N BGR images and ``Ytrain`` N x 5 targets
[gradient direction x, y, z, pitch, roll], likewise ``Xval``/``Yval``, ``Xtest``/``Ytest``;
``CNN/MTS_CNN_finetune_v1.py`` of lehnert/move_to_see reads it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from mts_eval.errors import MtsError
from mts_eval.importers import open_input
from mts_eval.replay import failure, trial_geometry
from mts_eval.report.stats import pair_keys

SPLITS = ("train", "val", "test")
# the trial conditions each example carries
CONDITION_KEYS: tuple[str, ...] = ("theta", "w1", "w2", "r", "sigma", "target_y", "target_z")
CONDITION_KEYS += ("occluder_y",)
CONDITION_KEYS += ("occluder_z", "array", "gradient_form")
# column -> (meaning, unit) for the dataset card; p_<i> and the condition are added
COLUMNS = {
    "image": ("the reference camera's image as replayed (rig rotation applied), PNG", "RGB"),
    "grad_dir_x": (
        "unit direction of the replayed array's gradient of f, array frame (NaN where the "
        "gradient is 0: no direction)",
        "1",
    ),
    "grad_dir_y": ("", "1"),
    "grad_dir_z": ("", "1"),
    "grad_norm": ("norm of that gradient (eq. 8)", "1/m"),
    "d_pitch": (
        "pitch correction of the centring step (NaN where the reference image shows no target)",
        "rad",
    ),
    "d_roll": ("roll correction of the centring step", "rad"),
    "grad_true_x": ("the true gradient of p at the reference camera (simulation)", "1/m"),
    "grad_true_y": ("", "1/m"),
    "grad_true_z": ("", "1/m"),
    "p_ref": ("target share of the reference image", "1"),
    "x": ("reference camera position in the base frame", "m"),
    "y": ("", "m"),
    "z": ("", "m"),
    "trial": ("trial id", ""),
    "method": ("3dmts or naive", ""),
    "step": ("step index within the trial", ""),
    "scene": ("the scene the trial ran on (splits never share one)", ""),
    "split": ("train, val or test", ""),
}


def split_scenes(scenes: list[str], fractions: tuple[float, ...], seed: int) -> dict[str, str]:
    """Each scene's split: a seeded permutation cut by ``fractions`` (train, val, test)."""
    order = np.random.default_rng(seed).permutation(sorted(set(scenes)))
    cuts = np.floor(np.cumsum(fractions)[:-1] * len(order) + 0.5).astype(int)
    return {str(s): SPLITS[k] for k, part in enumerate(np.split(order, cuts)) for s in part}


def examples(run: Any, rig: Any, fractions: tuple[float, ...], seed: int) -> pd.DataFrame:
    """One row per replayed step of every trial the replay could read: image (PNG bytes),
    targets, every camera's p, pose, trial, method, condition and split."""
    import cv2

    if len(fractions) != 3 or any(f < 0 for f in fractions) or not math.isclose(sum(fractions), 1):
        raise MtsError(f"split fractions must be three numbers >= 0 summing to 1, got {fractions}")
    trials = run.trials.assign(scene=pair_keys(run.trials))
    split = split_scenes(list(trials["scene"]), fractions, seed)
    keep = ["trial", "scene", *[c for c in trials.columns if c in CONDITION_KEYS]]
    rows = run.steps.merge(trials[keep], on="trial", how="inner")
    by_key = {(r["trial"], int(r["step"])): r for r in rows.to_dict("records")}
    out = []
    failed = {f["recording"] for f in run.failed}  # listed already: the others go on
    for inp in run.inputs:
        if str(inp.path) in failed:
            continue
        try:
            src = open_input(inp, rig)
        except MtsError as err:  # e.g. changed since it was replayed: listed, not exported
            run.failed.append(failure(inp.path, "export", err))
            continue
        try:
            ref = trial_geometry(src.meta, src.rig, run.config.geometry).ref_index
            for step in src.steps():
                row = by_key.get((src.trial_id, step.index))
                if row is None or not step.images or step.image(ref) is None:
                    continue
                bgr = np.ascontiguousarray(step.image(ref).rgb[..., ::-1])
                png = cv2.imencode(".png", bgr)[1].tobytes()  # lossless
                out.append(_example(row, png, split[str(row["scene"])]))
        finally:
            src.close()
    if not out:
        raise MtsError("no step with a reference image to export")
    return pd.DataFrame(out)


def _example(row: dict[str, Any], png: bytes, split: str) -> dict[str, Any]:
    grad = np.array([row["grad_x"], row["grad_y"], row["grad_z"]], dtype=float)
    norm = float(np.linalg.norm(grad))
    unit = grad / norm if norm > 0 else np.full(3, np.nan)
    true = [row.get(f"grad_true_{a}", math.nan) for a in "xyz"]
    cams = {k: row[k] for k in row if k.startswith("p_") and k[2:].isdigit()}
    ex: dict[str, Any] = {"image": {"bytes": png, "path": None}}
    ex |= {f"grad_dir_{a}": float(unit[i]) for i, a in enumerate("xyz")}
    ex |= {"grad_norm": norm, "d_pitch": row["d_pitch"], "d_roll": row["d_roll"]}
    ex |= {f"grad_true_{a}": float(v) for a, v in zip("xyz", true, strict=True)}
    ex |= {"p_ref": row["p_ref"], "x": row["x"], "y": row["y"], "z": row["z"], **cams}
    ex |= {"trial": row["trial"], "method": row["method"], "step": int(row["step"])}
    ex |= {"scene": str(row["scene"]), "split": split}
    ex |= {k: row[k] for k in CONDITION_KEYS if k in row}
    return ex


def write_parquet(table: pd.DataFrame, folder: Path) -> list[str]:
    """data/<split>.parquet with the Hugging Face features (Image for ``image``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name in SPLITS:
        part = table[table["split"] == name].reset_index(drop=True)
        if part.empty:
            continue
        arrow = pa.Table.from_pandas(part.drop(columns=["image"]), preserve_index=False)
        image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])  # HF Image storage
        arrow = arrow.add_column(0, "image", pa.array(list(part["image"]), type=image))
        features = {c: _feature(arrow.schema.field(c).type) for c in arrow.column_names}
        meta = {b"huggingface": json.dumps({"info": {"features": features}}).encode()}
        pq.write_table(arrow.replace_schema_metadata(meta), folder / f"{name}.parquet")
        written.append(f"data/{name}.parquet")
    return written


def _feature(kind: Any) -> dict[str, Any]:
    import pyarrow as pa

    if pa.types.is_struct(kind):
        return {"_type": "Image"}
    names = {pa.float64(): "float64", pa.int64(): "int64", pa.bool_(): "bool"}
    return {"dtype": names.get(kind, "string"), "_type": "Value"}


def _bgr(png: bytes) -> NDArray[np.uint8]:
    """An example's PNG decoded to BGR (as the authors' training set holds it)."""
    import cv2

    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MtsError("an example's image is not a decodable PNG")
    return np.asarray(bgr, np.uint8)


def write_mat(table: pd.DataFrame, path: Path) -> None:
    """The authors' layout: X<split> H x W x 3 x N (BGR) and Y<split> N x 5."""
    from scipy.io import savemat

    doc: dict[str, Any] = {}
    for name in SPLITS:
        part = table[table["split"] == name]
        if part.empty:
            continue
        images = [_bgr(b["bytes"]) for b in part["image"]]
        if len({im.shape for im in images}) != 1:
            raise MtsError(".mat export needs images of one size; the recordings mix sizes")
        doc[f"X{name}"] = np.stack(images, axis=-1)  # cv2 decodes to BGR, as the authors'
        targets = ["grad_dir_x", "grad_dir_y", "grad_dir_z", "d_pitch", "d_roll"]
        doc[f"Y{name}"] = part[targets].to_numpy(dtype=np.float64)
    savemat(path, doc, do_compression=True)


def card(table: pd.DataFrame, files: list[str], command: list[str], code: str) -> str:
    """The dataset card (README.md): what every column means, its unit, and how it was
    made (``code``: the SHA-256 of mts-eval's files)."""
    counts = table.groupby("split").size()
    scenes = table.groupby("split")["scene"].nunique().to_dict()
    lines = [
        "# mts-eval export: single-view training data (Deep-3DMTS)",
        "",
        f"Made by: `{' '.join(command)}` (mts-eval files SHA-256 `{code}`)",
        "",
        "One example per replayed step. Splits are by scene: no scene is in two splits.",
        "",
        "| split | examples | scenes |",
        "|---|---|---|",
        *(f"| {s} | {int(counts.get(s, 0))} | {scenes.get(s, 0)} |" for s in SPLITS),
        "",
        f"Targets not known (NaN): the gradient direction in "
        f"{int(table['grad_dir_x'].isna().sum())} example(s) (a zero gradient), pitch and "
        f"roll in {int(table['d_pitch'].isna().sum())} (no target in the reference image).",
        "",
        "Files: " + ", ".join(f"`{f}`" for f in files),
        "",
        "| column | meaning | unit |",
        "|---|---|---|",
    ]
    for col in table.columns:
        meaning, unit = COLUMNS.get(col, ("", ""))
        if col.startswith("p_") and col[2:].isdigit():
            meaning, unit = f"target share of camera {col[2:]}'s image", "1"
        elif col in CONDITION_KEYS:
            meaning = meaning or "the trial's condition"
        lines.append(f"| `{col}` | {meaning or '(as above)'} | {unit} |")
    lines += [
        "",
        "The targets are those of the replay's settings (run.json). In MTSdataset.mat, "
        "`Y*` columns are grad_dir_x, grad_dir_y, grad_dir_z, d_pitch, d_roll and `X*` "
        "images are BGR, as the authors' training script expects. A NaN target is not "
        "known (see the columns above): leave its example out of a loss on that target "
        "(`mts-eval estimator fit` does).",
    ]
    return "\n".join(lines) + "\n"
