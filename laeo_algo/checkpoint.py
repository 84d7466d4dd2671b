"""Atomic, self-describing checkpoints of a whole :class:`TrainState`.

One msgpack file (flax.serialization) holds the agent name, its config, the data spec, the step
and the full state (params, optimiser states, RNG), so a run resumes bit-for-bit and an agent can
be rebuilt without the dataset.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

from laeo_algo.errors import CheckpointError
from laeo_data import fileio

FORMAT = "laeo_algo.checkpoint"
#: 2: the observation standardisation (``meta["obs_norm"]``) is part of the agent. A version-1
#: checkpoint was trained on raw observations with no record of it; loading one would give an
#: agent whose inputs are silently wrong, so it is refused.
VERSION = 2
CHECKPOINT_NAME = "checkpoint.msgpack"


def checkpoint_path(path: str | os.PathLike[str]) -> Path:
    """A checkpoint file path: ``path`` itself, or ``path/checkpoint.msgpack`` for a directory."""
    p = Path(path)
    # A suffix-less path is a run directory unless it is an existing file (then it is read and
    # judged as a checkpoint, so a wrong file gets "not a checkpoint", not "no checkpoint").
    return p / CHECKPOINT_NAME if p.is_dir() or (p.suffix == "" and not p.is_file()) else p


def save_checkpoint(path: str | os.PathLike[str], state: Any, meta: dict[str, Any]) -> Path:
    """Write ``state`` + JSON-able ``meta`` atomically (temp file in the same dir, then rename)."""
    target = checkpoint_path(path)
    state_dict = jax.tree_util.tree_map(
        np.asarray, flax.serialization.to_state_dict(jax.device_get(state))
    )
    blob = flax.serialization.msgpack_serialize(
        {"format": FORMAT, "version": VERSION, "meta": json.dumps(meta), "state": state_dict}
    )
    return write_atomic(target, blob)


def write_atomic(target: Path, blob: bytes) -> Path:
    """Write ``blob`` to ``target`` all or nothing (laeo_data.fileio: temp file, fsync, rename)."""
    return fileio.atomic_write(target, blob)


def read_checkpoint(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(meta, raw state dict)`` of a checkpoint file; raises a clear error on a bad file."""
    target = checkpoint_path(path)
    if not target.exists():
        raise CheckpointError(
            f"{target}: no checkpoint there; give a run directory written by `laeo train` "
            "(or fit(checkpoint_dir=...)) or its checkpoint.msgpack"
        )
    try:
        raw = flax.serialization.msgpack_restore(target.read_bytes())
    except Exception as e:
        raise CheckpointError(
            f"{target}: not a readable laeo_algo checkpoint ({type(e).__name__}: {e}); "
            "it may be truncated or another kind of file: retrain to write a new one"
        ) from e
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"{target}: not a laeo_algo checkpoint (no laeo_algo format tag)")
    version = raw.get("version")
    if version != VERSION:
        why = (
            "it predates observation standardisation and records no input statistics"
            if isinstance(version, int) and version < VERSION
            else "it was written by a newer laeo"
        )
        raise CheckpointError(
            f"{target}: checkpoint format version {version}, this laeo reads version {VERSION} "
            f"({why}); retrain with this version (`laeo train DATASET --out DIR` or "
            "laeo_algo.fit(..., checkpoint_dir=DIR)) or use the laeo release that wrote it"
        )
    return json.loads(raw["meta"]), raw["state"]


def restore_state(template: Any, state_dict: dict[str, Any]) -> Any:
    """Fill a freshly initialised ``template`` state with checkpointed arrays."""
    restored = flax.serialization.from_state_dict(template, state_dict)
    return jax.tree_util.tree_map(jax.numpy.asarray, restored)
