"""The dataset catalog: resolve names, paths and versions, build on first use, load.

The catalog stands above the recipes: ``laeo_data.load("fetch_push")`` finds the latest version
that has a recipe, builds it the first time (:func:`laeo_data.build.build`) and reads it with
:func:`laeo_data.format.load_dataset_file`. A name without a recipe (a dataset the user wrote
into ``$LAEO_DATA_DIR``) resolves to its latest local file. The file format itself knows
nothing of names or recipes.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Any

from laeo_data import build as builder
from laeo_data import paths, recipes
from laeo_data.dataset import Dataset, DatasetError
from laeo_data.format import load_dataset_file, verify_file


def _known_names() -> list[str]:
    names = set(paths.local_datasets())
    with contextlib.suppress(Exception):
        names.update(recipes.known_names())
    return sorted(names)


def resolve_path(
    name_or_path: str | os.PathLike[str],
    *,
    build: bool = True,
    progress: bool = True,
    version: int | None = None,
    quiet: bool = False,
) -> Path:
    """Turn a dataset name, ``name-vN`` or path into a local file, building it if allowed.

    A name without a version means the latest version that has a recipe (a name without a
    recipe: the latest local file). When older versions of it are on disk, a one-line notice
    says so (unless ``quiet``).
    """
    if paths.looks_like_path(name_or_path):
        return Path(name_or_path).expanduser()
    spec = str(name_or_path)
    name, pinned = paths.parse_name(spec)
    if version is not None:
        if pinned is not None and pinned != version:
            raise DatasetError(
                f"{spec!r} pins version {pinned} but version={version} was passed",
                fix="pin the version once, in the name or as version=",
            )
        pinned = version
    root = paths.data_dir()
    local = paths.local_datasets().get(name, {})
    recipe_versions: list[int] = []
    with contextlib.suppress(Exception):  # no recipe of that name (KeyError), a broken one
        recipe_versions = list(recipes.versions(name))
    if not recipe_versions:  # a dataset the user made: only what is on disk
        if local and (pinned is None or pinned in local):
            return local[max(local) if pinned is None else pinned]
        if local:
            raise DatasetError(
                f"version {pinned} of dataset {name!r} is not in {root}; local versions: "
                f"{sorted(local)}",
                path=root,
            )
        known = _known_names()
        if len(known) <= 12:  # few enough to list
            names = f"; known datasets: {', '.join(known) or '(none)'}"
        else:  # the closest name and what is on disk, not every recipe
            on_disk = sorted(paths.local_datasets())
            names = f"; on disk: {', '.join(on_disk[:10]) or '(none)'}" + (
                f" and {len(on_disk) - 10} more" if len(on_disk) > 10 else ""
            )
        raise DatasetError(
            f"unknown dataset {spec!r}{paths.did_you_mean(name, known)}{names}",
            path=root,
            fix=f"pick one of the {len(known)} names `laeo-data list` shows, or pass a path to "
            "a .h5 file",
        )
    want = max(recipe_versions) if pinned is None else pinned
    older = sorted(v for v in local if v < want)
    if pinned is None and older and not quiet:
        print(
            f"laeo_data: {name!r} v{want} is the latest; v{', v'.join(map(str, older))} also on "
            f"disk (load({name!r}, version={older[-1]}) to use it)",
            file=sys.stderr,
        )
    if want in local:
        return local[want]
    if want not in recipe_versions:
        raise DatasetError(
            f"dataset {name!r} version {want} is not in {root} and has no recipe; recipe "
            f"versions: {', '.join(f'v{v}' for v in recipe_versions)}",
            path=root,
            fix=f"load {name!r} (latest) or copy the -v{want} file into {root}",
        )
    if not build:
        raise DatasetError(
            f"dataset {name!r} v{want} is not built yet (looked in {root})",
            path=root,
            fix=f"build it with `laeo-data build {name}-v{want}` (in Python: "
            "laeo_data.load(name) builds on first use)",
        )
    print(f"laeo_data: building dataset {name!r} v{want} into {root} ...", file=sys.stderr)
    built = builder.build(f"{name}-v{want}", progress=progress)
    return Path(built) if built is not None else paths.dataset_path(name, want)


def load(
    name_or_path: str | os.PathLike[str],
    *,
    build: bool = True,
    lazy: bool | str = "auto",
    verify: bool = False,
    sim_state: bool = True,
    min_success_examples: int | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    quiet: bool = False,
    version: int | None = None,
) -> Dataset:
    """Load a dataset by name (``"fetch_push"``, ``"fetch_push-v1"``) or path.

    Args:
        name_or_path: a dataset name (the latest version that has a recipe, built on first
            use; a name without a recipe: the latest local file under ``$LAEO_DATA_DIR``), a
            pinned ``name-vN``, or a path to a ``.h5`` file.
        build: build a named dataset from its recipe when it is not on disk yet.
        lazy: how to hold images: ``"auto"`` (in RAM unless they exceed half the available
            memory), ``False``/``"eager"``, ``"mmap"`` (an uncompressed memory-mapped cache file
            next to the dataset, built once), ``"chunked"`` (:class:`LazyArray` reading HDF5
            chunks on demand), or ``True`` (mmap when the disk has room, else chunked). In lazy
            modes qpos/qvel are :class:`LazyArray` too. States and actions are always in RAM.
        verify: re-hash the whole file against its recorded ``content_sha256`` first.
        sim_state: load qpos/qvel (skip them to save memory when no re-rendering is needed).
        min_success_examples: raise if the success-example pool is smaller than this.
        cache_dir: where ``lazy="mmap"`` puts its cache (default: next to the dataset).
        quiet: do not print the file location (or the notice about older versions on disk).
        version: pin a version (same as the name ``name-vN``), e.g. ``version=1``.

    Raises:
        DatasetError: unknown name, missing or bad file; the message names the file and the fix.
    """
    path = resolve_path(name_or_path, build=build, progress=not quiet, version=version, quiet=quiet)
    return load_dataset_file(
        path,
        lazy=lazy,
        verify=verify,
        sim_state=sim_state,
        min_success_examples=min_success_examples,
        cache_dir=cache_dir,
        quiet=quiet,
    )


def verify(name_or_path: str | os.PathLike[str]) -> dict[str, Any]:
    """Verify a local dataset (by name or path): raises :class:`DatasetError` on any problem.

    Returns a small report (path, content hash, row counts) when the file is sound.
    """
    return verify_file(resolve_path(name_or_path, build=False))


__all__ = ["load", "resolve_path", "verify"]
