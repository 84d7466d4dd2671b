"""Validation: in-memory splits before writing, and a file's structure before reading it.

Both iterate the field table of :mod:`laeo_data.format.schema`; neither reads bulk data.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import h5py
import numpy as np

from laeo_data.dataset import DatasetError, Split
from laeo_data.format.schema import (
    ACTION_BOUND,
    FINITE_FIELDS,
    REBUILD,
    SHAPED_SPLIT_FIELDS,
    SPLIT_FIELDS,
    SPLITS,
    SUCCESS_FIELDS,
    SUCCESS_GROUP,
)

_ROW_WORDS = {"obs": "T+1 observations", "act": "T actions", "episode": "one row"}


def check_finite(array: Any, what: str, path: Any) -> None:
    """Refuse NaN/inf in a float array (anything else passes)."""
    if isinstance(array, np.ndarray) and array.dtype.kind == "f" and array.size:
        finite = np.isfinite(array)
        if not finite.all():
            bad = np.argwhere(~finite)[0]
            raise DatasetError(
                f"{what} holds {int((~finite).sum())} NaN/inf values (first at row {bad[0]})",
                path=path,
                fix="the data are corrupt or a collection diverged; " + REBUILD,
            )


def check_actions(array: Any, what: str, path: Any, *, fix: str | None = None) -> None:
    """Actions are normalised to [-1, 1] (the format's contract; the LAEO envs' action space)."""
    if isinstance(array, np.ndarray) and array.size:
        outside = np.abs(array) > ACTION_BOUND
        if outside.any():
            row = int(np.argwhere(outside)[0][0])
            raise DatasetError(
                f"{what} has {int(outside.sum())} values outside [-1, 1] (first at row {row}, "
                f"max |a| = {float(np.abs(array).max()):.4g})",
                path=path,
                fix=fix
                or "scale the actions to [-1, 1] (divide by the action bound) and write the "
                "file again",
            )


def policy_param_names(ds: h5py.Dataset, path: Any) -> tuple[str, ...]:
    """The column names stored on ``policy_params`` (a JSON list, one name per column)."""
    raw = ds.attrs.get("names", "[]")
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    try:
        names = json.loads(str(raw))
    except ValueError:
        names = None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise DatasetError(
            f"{ds.name} attrs['names'] is not a JSON list of strings ({str(raw)[:60]!r})",
            path=path,
            fix=REBUILD,
        )
    if names and len(names) != ds.shape[1]:
        raise DatasetError(
            f"{ds.name} has {ds.shape[1]} columns but attrs['names'] lists {len(names)} names",
            path=path,
            fix=REBUILD,
        )
    return tuple(names)


def source_split(ds: h5py.Dataset, path: Any) -> np.ndarray:
    """The success examples' ``source_split`` labels as text (ASCII only)."""
    try:
        return ds[()].astype(str)
    except UnicodeDecodeError:
        raise DatasetError(
            f"{ds.name} holds bytes that are not ASCII text", path=path, fix=REBUILD
        ) from None


def check_split_in_memory(s: Split, what: str, path: Any) -> None:
    """Shape checks on a Split before writing it."""
    e, n_act = s.num_episodes, s.num_transitions
    n_obs = n_act + e
    if (s.lengths < 0).any():
        raise DatasetError(f"{what}: negative episode lengths", path=path)
    rows = {"obs": n_obs, "act": n_act, "episode": e}
    for fld in SPLIT_FIELDS:
        if fld.attr is None or fld.attr == "lengths":  # derived, or what defines the rows
            continue
        value = getattr(s, fld.attr)
        if value is None:
            continue
        shape = tuple(value.shape)
        if len(shape) != fld.ndim or shape[0] != rows[fld.rows]:
            raise DatasetError(
                f"{what}: {fld.name} has shape {shape}, expected {fld.ndim}-D with "
                f"{rows[fld.rows]} rows ({e} episodes, {n_act} actions, T+1 observations per "
                "episode)",
                path=path,
            )
    for name in FINITE_FIELDS:
        check_finite(getattr(s, name), f"{what} {name}", path)
    check_actions(np.asarray(s.actions), f"{what} actions", path)
    if s.policy_params is not None:
        check_finite(np.asarray(s.policy_params, dtype=np.float64), f"{what} policy_params", path)
        names = tuple(s.policy_param_names)
        if names and len(names) != s.policy_params.shape[1]:
            raise DatasetError(
                f"{what}: policy_params has {s.policy_params.shape[1]} columns but "
                f"policy_param_names lists {len(names)} names {list(names)}",
                path=path,
                fix="give one name per policy parameter",
            )


def missing(path: Any, what: str) -> DatasetError:
    """The error for a group or field the file lacks."""
    return DatasetError(
        f"missing {what}",
        path=path,
        fix="the file is incomplete or was not written by laeo_data; " + REBUILD,
    )


def check_structure(f: h5py.File, meta: Mapping[str, Any], path: Any) -> dict[str, Any]:
    """Check groups, fields, dtypes and every shape relation without reading bulk data.

    Returns the row counts: ``{split: {"obs", "act", "episode"}, "success_examples": n}``.
    """
    info: dict[str, Any] = {}
    dims: dict[str, tuple[int, ...]] = {}
    for split in SPLITS:
        if split not in f or not isinstance(f[split], h5py.Group):
            raise missing(path, f"group /{split}")
        g = f[split]
        _check_split_fields(g, split, path)
        lengths = g["episode_lengths"][()]
        e = len(lengths)
        if (lengths < 0).any():
            raise DatasetError(
                f"/{split}/episode_lengths has negative entries", path=path, fix=REBUILD
            )
        n_act = int(lengths.sum())
        n_obs = n_act + e
        rows = {"obs": n_obs, "act": n_act, "episode": e}
        for fld in SPLIT_FIELDS:
            if fld.name in g and g[fld.name].shape[0] != rows[fld.rows]:
                raise DatasetError(
                    f"shape mismatch: /{split}/{fld.name} has {g[fld.name].shape[0]} rows but "
                    f"the episode_lengths ({e} episodes, sum {n_act}) imply {rows[fld.rows]} "
                    f"({_ROW_WORDS[fld.rows]} per episode)",
                    path=path,
                    fix=REBUILD,
                )
        starts = g["episode_starts"][()]
        expected = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]) if e else starts
        if not np.array_equal(starts, expected):
            raise DatasetError(
                f"/{split}/episode_starts disagree with episode_lengths", path=path, fix=REBUILD
            )
        for name in SHAPED_SPLIT_FIELDS:
            if name in g:
                dims[f"{split}:{name}"] = tuple(g[name].shape[1:])
        info[split] = rows
    if info["train"]["episode"] == 0 or info["train"]["act"] == 0:
        raise DatasetError(
            "the train split has no transitions (every dataset needs at least one train "
            "episode with at least one action; the writer never writes such a file)",
            path=path,
            fix="write the file again with train episodes; " + REBUILD,
        )
    for name in SHAPED_SPLIT_FIELDS:
        a, b = dims.get(f"train:{name}"), dims.get(f"val:{name}")
        if (a is None) != (b is None) or (a is not None and a != b):
            raise DatasetError(
                f"shape mismatch: /train/{name} rows are {a}, /val/{name} {b}",
                path=path,
                fix=REBUILD,
            )
    info["success_examples"] = _check_success_group(f, dims, path)
    counts = meta.get("counts") or {}
    for split in SPLITS:
        recorded = counts.get(f"{split}_episodes")
        if recorded is not None and recorded != info[split]["episode"]:
            raise DatasetError(
                f"metadata counts {recorded} {split} episodes, the file holds "
                f"{info[split]['episode']}",
                path=path,
                fix=REBUILD,
            )
    return info


def _check_split_fields(g: h5py.Group, split: str, path: Any) -> None:
    """Every required field is there; every field present has its dtype and rank."""
    for fld in SPLIT_FIELDS:
        if fld.name not in g:
            if fld.required:
                raise missing(path, f"field /{split}/{fld.name}")
            continue
        ds = g[fld.name]
        if not isinstance(ds, h5py.Dataset) or ds.ndim != fld.ndim:
            raise DatasetError(
                f"/{split}/{fld.name} must be a {fld.ndim}-D array, got shape "
                f"{getattr(ds, 'shape', '?')}",
                path=path,
                fix=REBUILD,
            )
        if ds.dtype != fld.dtype:
            raise DatasetError(
                f"/{split}/{fld.name} has dtype {ds.dtype}, expected {fld.dtype}",
                path=path,
                fix=REBUILD,
            )


def _check_success_group(f: h5py.File, dims: dict[str, tuple[int, ...]], path: Any) -> int:
    """The success-example group's fields and shapes; returns the pool size."""
    if SUCCESS_GROUP not in f:
        raise missing(path, f"group /{SUCCESS_GROUP}")
    g = f[SUCCESS_GROUP]
    for fld in SUCCESS_FIELDS:
        if fld.name not in g:
            if fld.required:
                raise missing(path, f"field /{SUCCESS_GROUP}/{fld.name}")
            continue
        ds = g[fld.name]
        # source_split is fixed-width ASCII of any width (long labels widen it).
        ok_dtype = ds.dtype.kind == "S" if fld.name == "source_split" else ds.dtype == fld.dtype
        if ds.ndim != fld.ndim or not ok_dtype:
            raise DatasetError(
                f"/{SUCCESS_GROUP}/{fld.name} has shape {ds.shape} dtype "
                f"{ds.dtype}, expected {fld.ndim}-D {fld.dtype}",
                path=path,
                fix=REBUILD,
            )
    n_ex = g["observations"].shape[0]
    if n_ex < 1:
        raise DatasetError("the success-example pool is empty", path=path, fix=REBUILD)
    for fld in SUCCESS_FIELDS:
        if fld.name in g and g[fld.name].shape[0] != n_ex:
            raise DatasetError(
                f"shape mismatch: /{SUCCESS_GROUP}/{fld.name} has "
                f"{g[fld.name].shape[0]} rows, observations {n_ex}",
                path=path,
                fix=REBUILD,
            )
    if g["observations"].shape[1:] != dims["train:observations"]:
        raise DatasetError(
            f"shape mismatch: success example observations are {g['observations'].shape[1:]}, "
            f"dataset observations {dims['train:observations']}",
            path=path,
            fix=REBUILD,
        )
    image_dims = dims.get("train:images")
    ex_images = tuple(g["images"].shape[1:]) if "images" in g else None
    if ex_images is not None and image_dims is not None and ex_images != image_dims:
        raise DatasetError(
            f"image dims mismatch: success example images are {ex_images}, "
            f"dataset images {image_dims}",
            path=path,
            fix=REBUILD,
        )
    if image_dims is not None and ex_images is None:
        raise missing(path, f"field /{SUCCESS_GROUP}/images (the dataset has images)")
    return n_ex
