"""Where datasets live and how names resolve to files.

Data root: ``$LAEO_DATA_DIR``, default ``~/.laeo/datasets``. Each dataset version is one file
``<name>-v<version>.h5`` directly in the root. ``"name"`` resolves to the highest local version,
``"name-v3"`` pins version 3, and anything that looks like a path (has a directory separator or
an ``.h5`` suffix, or exists) is used as it is.

Results root (what the experiments and the curation commands write: ``laeo reproduce``,
``laeo investigate``, ``laeo reference``, ``laeo-data cards``): ``$LAEO_RESULTS_DIR``, default
``~/.laeo/results``, outside any checkout; ``--project-results`` picks the checkout's own
folders instead (:func:`checkout_dir`).

Temporary files of writers in progress are named ``.<final name>.<pid>.<random>.tmp`` (hidden,
no ``.h5`` suffix; :mod:`laeo_data.fileio`), so name resolution can never pick up a half-written
file.
"""

from __future__ import annotations

import difflib
import os
import re
from collections.abc import Iterable
from pathlib import Path

# Temp names, locks and fsync live in fileio; kept importable from here (``paths.file_lock``).
from laeo_data.fileio import clean_stale_temps, file_lock, fsync_dir, temp_path_for

DATA_DIR_ENV = "LAEO_DATA_DIR"
DEFAULT_DATA_DIR = "~/.laeo/datasets"
RESULTS_DIR_ENV = "LAEO_RESULTS_DIR"
DEFAULT_RESULTS_DIR = "~/.laeo/results"
SUFFIX = ".h5"

_FILE_RE = re.compile(r"^(?P<name>[^.][^/]*?)-v(?P<version>\d+)\.h5$")
_NAME_RE = re.compile(r"^(?P<name>.+?)(?:-v(?P<version>\d+))?$")


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """``" (did you mean 'x'?)"`` with the closest of ``choices``, or ``""`` if none is close:
    the hint every unknown name (dataset, method, preset, config field) gets."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def data_dir() -> Path:
    """The data root: ``$LAEO_DATA_DIR`` or ``~/.laeo/datasets`` (not created here).

    Raises:
        DatasetError: the root, or a directory above it, is an existing regular file (so it
            could never be created or read).
    """
    root = Path(os.environ.get(DATA_DIR_ENV) or DEFAULT_DATA_DIR).expanduser()
    for parent in (root, *root.parents):
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                from laeo_data.dataset import DatasetError  # dataset.py imports nothing of ours

                source = f"${DATA_DIR_ENV}" if os.environ.get(DATA_DIR_ENV) else "the default"
                raise DatasetError(
                    f"the data root {root} ({source}) cannot be a directory: {parent} is a "
                    "file, not a directory",
                    fix=f"set {DATA_DIR_ENV} to a directory (or a path that does not exist yet)",
                )
            break
    return root


def file_name(name: str, version: int) -> str:
    """``<name>-v<version>.h5``."""
    return f"{name}-v{int(version)}{SUFFIX}"


def dataset_path(name: str, version: int, root: str | os.PathLike[str] | None = None) -> Path:
    """Where version ``version`` of dataset ``name`` lives (whether or not it exists)."""
    return (Path(root) if root is not None else data_dir()) / file_name(name, version)


def parse_name(spec: str) -> tuple[str, int | None]:
    """``"fetch_push-v2"`` -> ``("fetch_push", 2)``; ``"fetch_push"`` -> ``("fetch_push", None)``."""
    match = _NAME_RE.match(spec)
    if match is None:  # pragma: no cover - the pattern matches every non-empty string
        raise ValueError(f"not a dataset name: {spec!r}")
    version = match.group("version")
    return match.group("name"), (int(version) if version is not None else None)


def looks_like_path(spec: str | os.PathLike[str]) -> bool:
    """Whether ``spec`` should be treated as a file path rather than a dataset name."""
    if isinstance(spec, os.PathLike):
        return True
    return os.sep in spec or spec.endswith(SUFFIX) or spec.startswith("~") or Path(spec).is_file()


def local_datasets(root: str | os.PathLike[str] | None = None) -> dict[str, dict[int, Path]]:
    """Every ``<name>-v<version>.h5`` in the data root: ``{name: {version: path}}``."""
    root = Path(root) if root is not None else data_dir()
    out: dict[str, dict[int, Path]] = {}
    if not root.is_dir():
        return out
    for entry in root.iterdir():
        match = _FILE_RE.match(entry.name)
        if match and entry.is_file():
            out.setdefault(match.group("name"), {})[int(match.group("version"))] = entry
    return out


def resolve(spec: str, root: str | os.PathLike[str] | None = None) -> Path | None:
    """The local file for a dataset name (``None`` when no matching version is on disk)."""
    name, version = parse_name(spec)
    versions = local_datasets(root).get(name, {})
    if not versions:
        return None
    if version is None:
        return versions[max(versions)]
    return versions.get(version)


def results_dir() -> Path:
    """Where results go by default: ``$LAEO_RESULTS_DIR`` or ``~/.laeo/results`` (not created
    here), never the checkout (``--project-results`` writes there, :func:`checkout_dir`)."""
    return Path(os.environ.get(RESULTS_DIR_ENV) or DEFAULT_RESULTS_DIR).expanduser()


def checkout_dir() -> Path | None:
    """The source checkout these packages run from (its ``pyproject.toml`` and ``datasets/``
    next to the package), or ``None`` for an installed wheel."""
    checkout = Path(__file__).resolve().parents[1]
    if (checkout / "pyproject.toml").is_file() and (checkout / "datasets").is_dir():
        return checkout
    return None


__all__ = [
    "DATA_DIR_ENV",
    "DEFAULT_DATA_DIR",
    "DEFAULT_RESULTS_DIR",
    "RESULTS_DIR_ENV",
    "SUFFIX",
    "checkout_dir",
    "clean_stale_temps",
    "data_dir",
    "dataset_path",
    "file_lock",
    "file_name",
    "fsync_dir",
    "local_datasets",
    "looks_like_path",
    "parse_name",
    "resolve",
    "results_dir",
    "temp_path_for",
]


def recipe_dir() -> Path:
    """Where the recipe files are: the repository's ``datasets/`` or the packaged copy."""
    checkout = checkout_dir()
    if checkout is not None:
        return checkout / "datasets"  # a source checkout (editable install)
    import importlib.resources

    # An installed wheel: the files ship as the data-only package ``laeo_data.recipe_files``,
    # which importlib exposes as a (multiplexed) traversable; any one file gives its folder.
    packaged = importlib.resources.files("laeo_data.recipe_files")
    for entry in packaged.iterdir():
        if entry.name.endswith(".json"):
            return Path(str(entry)).parent
    raise FileNotFoundError(f"no dataset recipes found in {packaged}; reinstall laeo")
