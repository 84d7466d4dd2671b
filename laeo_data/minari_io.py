"""Convert between laeo datasets and Minari (Farama's offline-RL dataset standard).

Mapping (laeo -> Minari), chosen so a Minari dataset of ours looks like data recorded from the
matching ``LAEO/...`` env with ``minari.DataCollector``:

* ``observations``: the state, or for image datasets the image (the image envs observe only
  the image); the state then goes to ``infos["state"]``;
* ``actions``; ``rewards[t] = success[t + 1]`` (the LAEO envs' reward is the oracle success flag);
* ``terminations`` all False, ``truncations`` True at the last step (the TimeLimit);
* ``infos``: ``is_success`` (T+1), and ``qpos``/``qvel`` when stored; episode ``seed`` = reset seed;
* per-episode metadata ``laeo_split`` (``"train"``/``"val"``) and ``laeo_policy_params``;
* dataset metadata key ``laeo`` holds our JSON metadata; the success examples, which Minari has no
  place for, go to ``laeo_success_examples.npz`` beside Minari's ``data/main_data.hdf5``.

Images are stored losslessly (``jpeg_encoding=False``; Minari's default JPEG is lossy).

Spaces: the export declares the env's own observation and action spaces (the env is built once
from ``env_id``/``env_kwargs``), so Minari's env-recovery check passes; data of an env laeo does
not know get spaces derived from the data (actions in [-1, 1]).

Round trip: export then import gives a file with the same ``content_sha256``. The import
records where it came from under the metadata key ``imported_from``, which the content hash
leaves out (like ``created``).

Dataset ids: :func:`minari_dataset_id` turns any laeo dataset name into a valid Minari id,
``laeo/<name>-v0`` with every character Minari does not allow replaced (``.`` -> ``p``, so
``fetch_push_image_0.1x`` -> ``laeo/fetch_push_image_0p1x-v0``); the original name stays in
the ``laeo`` metadata, so import restores it.

Importing also accepts Minari datasets that did not come from laeo: observations that are a Box
are the state (or the image, if uint8 HxWxC); Dict observations are flattened (non-image leaves
in sorted key order) unless ``observation_key`` picks one. Success comes from ``infos`` (
``is_success``/``success``) or, failing that, ``rewards > 0``.
"""

from __future__ import annotations

import inspect
import json
import os
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from laeo_data.dataset import Dataset, DatasetError, Split, SuccessExamples, concat_episodes

SIDECAR = "laeo_success_examples.npz"
#: Metadata key of an imported file that says where it came from (left out of the hash).
PROVENANCE_KEY = "imported_from"
#: Minari's id grammar, ``(namespace/)name(-vN)`` (``minari.dataset.minari_dataset``).
_MINARI_ID_RE = re.compile(
    r"^(?:(?P<namespace>[-_\w][-_\w/]*[-_\w]+)/)?(?P<dataset>[-_\w]+?)(?:-v(?P<version>\d+))?$"
)


def require_minari() -> Any:
    """The ``minari`` module, or an ImportError that says how to install it."""
    try:
        import minari
    except ImportError:
        raise ImportError(
            "Minari conversion needs the minari package, which is not installed. "
            "Fix: pip install 'laeo[minari]'",
            name="minari",
        ) from None
    return minari


_require_minari = require_minari  # the old private name


def minari_dataset_id(name: str, *, namespace: str = "laeo", version: int = 0) -> str:
    """A valid Minari id for a laeo dataset name: ``laeo/<name>-v0``.

    Minari ids allow only letters, digits, ``_`` and ``-`` in a name; ``.`` becomes ``p``
    (``0.1x`` -> ``0p1x``) and any other character ``_``.
    """
    safe = re.sub(r"[^-\w]", lambda m: "p" if m.group() == "." else "_", str(name)) or "dataset"
    return f"{namespace}/{safe}-v{int(version)}"


def check_dataset_id(dataset_id: str, name: str | None = None) -> None:
    """Raise a :class:`DatasetError` naming a valid id if Minari would reject ``dataset_id``."""
    match = _MINARI_ID_RE.fullmatch(dataset_id)
    if match is None or match.group("version") is None:
        base = dataset_id.rsplit("/", 1)[-1]
        base = re.sub(r"-v\d+$", "", base)
        raise DatasetError(
            f"{dataset_id!r} is not a valid Minari dataset id (namespace/name-vN, where the "
            "name has only letters, digits, '_' and '-')",
            fix=f"use {minari_dataset_id(name or base)!r}",
        )


def _data_spaces(dataset: Dataset) -> tuple[gym.Space, gym.Space]:
    """Spaces derived from the data alone (for data of an env laeo does not know)."""
    train = dataset.train
    act_dim = train.actions.shape[1]
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(act_dim,), dtype=np.float32)
    if train.images is not None:
        obs_space: gym.Space = gym.spaces.Box(
            0, 255, shape=tuple(train.images.shape[1:]), dtype=np.uint8
        )
    else:
        obs_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(train.observations.shape[1],), dtype=np.float32
        )
    return obs_space, action_space


def _data_shapes(dataset: Dataset) -> tuple[tuple[int, ...], tuple[int, ...]]:
    train = dataset.train
    obs = train.images if train.images is not None else train.observations
    return tuple(obs.shape[1:]), tuple(train.actions.shape[1:])


def _spaces(
    dataset: Dataset, env: str | gym.Env | gym.envs.registration.EnvSpec | None
) -> tuple[gym.Space, gym.Space]:
    """The env's own spaces (``env`` or the dataset's ``env_id``), else spaces from the data.

    An explicitly given env whose spaces do not fit the data is an error; an ``env_id`` recorded
    in the metadata that cannot be built (or does not fit) falls back to the data's spaces.
    """
    explicit = env is not None
    if env is None:
        if dataset.env_id is None or dataset.env_id not in gym.registry:
            return _data_spaces(dataset)
        env = dataset.env_id
    try:
        if isinstance(env, gym.Env):
            obs_space, act_space = env.observation_space, env.action_space
        else:
            env_id = env.id if isinstance(env, gym.envs.registration.EnvSpec) else str(env)
            kwargs = dataset.env_kwargs if env_id == dataset.env_id else {}
            made = gym.make(env, **kwargs)
            try:
                obs_space, act_space = made.observation_space, made.action_space
            finally:
                made.close()
    except Exception as err:  # any failure to build the env
        if explicit:
            raise DatasetError(
                f"cannot build env {env!r} to read its spaces ({type(err).__name__}: {err})",
                path=dataset.path,
                fix="install what the env needs, or pass env=None to export without an env",
            ) from None
        warnings.warn(
            f"laeo_data: cannot build {dataset.env_id!r} ({err}); the Minari export declares "
            "spaces derived from the data",
            stacklevel=3,
        )
        return _data_spaces(dataset)
    obs_shape, act_shape = _data_shapes(dataset)
    fits = (
        isinstance(obs_space, gym.spaces.Box)
        and isinstance(act_space, gym.spaces.Box)
        and tuple(obs_space.shape) == obs_shape
        and tuple(act_space.shape) == act_shape
    )
    if not fits:
        if explicit:
            raise DatasetError(
                f"env {env!r} has spaces {obs_space} / {act_space}, the data observations "
                f"{obs_shape} and actions {act_shape}",
                path=dataset.path,
                fix="pass the env the data came from, or env=None",
            )
        return _data_spaces(dataset)
    return obs_space, act_space


def default_env_spec(dataset: Dataset) -> tuple[gym.envs.registration.EnvSpec | None, str]:
    """``(spec, why)``: the env spec ``laeo-data export-minari`` records by default.

    The dataset's registered env with its stored kwargs, so that Minari's
    ``recover_environment()`` rebuilds the exact env the data came from; ``None`` (and the
    reason) when the dataset records no env, or that env cannot be built or does not fit the
    data."""
    import dataclasses

    from laeo_data.envs import register_envs

    if dataset.env_id is None:
        return None, "the dataset records no env id"
    register_envs()
    if dataset.env_id not in gym.registry:
        return None, f"{dataset.env_id!r} is not a registered gymnasium env"
    spec = gym.spec(dataset.env_id)
    spec = dataclasses.replace(spec, kwargs={**spec.kwargs, **dataset.env_kwargs})
    try:
        _spaces(dataset, spec)  # builds it once; raises if it cannot or does not fit
        spec.to_json()  # Minari stores it as JSON
    except (DatasetError, ValueError, TypeError) as err:
        return None, " ".join(str(err).split())
    return spec, f"{dataset.env_id} {dataset.env_kwargs or ''}".rstrip()


def export_minari(
    dataset: Dataset,
    dataset_id: str | None = None,
    *,
    env: str | gym.Env | gym.envs.registration.EnvSpec | None = None,
    include_val: bool = True,
    description: str | None = None,
    author: str | None = None,
    algorithm_name: str = "laeo_data scripted experts",
    **minari_kwargs: Any,
) -> Any:
    """Write ``dataset`` as the Minari dataset ``dataset_id`` (in ``$MINARI_DATASETS_PATH``).

    Args:
        dataset: a loaded :class:`~laeo_data.dataset.Dataset`.
        dataset_id: Minari id, ``namespace/name-v0`` style; ``None``:
            :func:`minari_dataset_id` of the dataset's name.
        env: passed to Minari to record an env spec (``None``: record none). The declared
            spaces are the env's own either way: those of ``env``, else of the dataset's
            ``env_id`` when that env is registered and matches the data, else derived from
            the data.
        include_val: also export the val episodes (marked ``laeo_split="val"``).
        minari_kwargs: more arguments for ``minari.create_dataset_from_buffers``.

    Returns:
        the ``minari.MinariDataset``.
    """
    minari = require_minari()
    from minari.data_collector import EpisodeBuffer

    if dataset_id is None:
        dataset_id = minari_dataset_id(dataset.name or "dataset")
    check_dataset_id(dataset_id, dataset.name)
    obs_space, action_space = _spaces(dataset, env)
    image = dataset.is_image
    buffers: list[Any] = []
    episode_meta: list[dict[str, Any]] = []
    splits = [("train", dataset.train)] + ([("val", dataset.val)] if include_val else [])
    for split_name, split in splits:
        for e in range(split.num_episodes):
            ep = split.episode(e)
            infos: dict[str, Any] = {"is_success": np.asarray(ep["success"], dtype=bool)}
            if image:
                infos["state"] = ep["observations"]
            for key in ("qpos", "qvel"):
                if key in ep:
                    infos[key] = ep[key]
            t = len(ep["actions"])
            truncations = np.zeros(t, dtype=bool)
            if t:
                truncations[-1] = True
            seed = int(ep["reset_seed"]) if "reset_seed" in ep else None
            buffers.append(
                EpisodeBuffer(
                    id=len(buffers),
                    seed=seed,
                    observations=ep["images"] if image else ep["observations"],
                    actions=ep["actions"],
                    rewards=np.asarray(ep["success"][1:], dtype=np.float64),
                    terminations=np.zeros(t, dtype=bool),
                    truncations=truncations,
                    infos=infos,
                )
            )
            meta: dict[str, Any] = {"laeo_split": split_name}
            if "policy_params" in ep:
                meta["laeo_policy_params"] = np.asarray(ep["policy_params"], dtype=np.float64)
            episode_meta.append(meta)
    kwargs: dict[str, Any] = dict(minari_kwargs)
    _add_reference_returns(kwargs, dataset, env)
    if "jpeg_encoding" in inspect.signature(minari.create_dataset_from_buffers).parameters:
        kwargs.setdefault("jpeg_encoding", False)  # lossless, like our own files
    with warnings.catch_warnings():
        # Minari warns about every optional field left empty (author email, eval env, ...).
        warnings.filterwarnings(
            "ignore", message=r".*(is set to None|env_spec is None).*", category=UserWarning
        )
        out = minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=buffers,
            env=env,
            observation_space=obs_space,
            action_space=action_space,
            algorithm_name=algorithm_name,
            author=author,
            description=description or f"laeo dataset {dataset.name!r} exported to Minari",
            **kwargs,
        )
    out.storage.update_episode_metadata(episode_meta)
    laeo_meta = {
        k: v for k, v in dataset.metadata.items() if k not in ("lazy_mode", PROVENANCE_KEY)
    }
    laeo_meta["policy_param_names"] = list(dataset.train.policy_param_names)
    out.storage.update_metadata({"laeo": json.dumps(laeo_meta, allow_nan=False)})
    ex = dataset.success_examples
    sidecar = {"observations": ex.observations}
    for key in ("images", "source_episode", "source_step", "source_split"):
        value = getattr(ex, key)
        if value is not None:
            sidecar[key] = np.asarray(value)
    if "source_split" in sidecar:
        sidecar["source_split"] = sidecar["source_split"].astype(str)
    if ex.judged_by is not None:
        sidecar["judged_by"] = np.asarray(str(ex.judged_by))
    np.savez(Path(out.storage.data_path) / SIDECAR, **sidecar)
    return out


def reference_returns(dataset: Dataset) -> tuple[float, float] | None:
    """Minari's ``(ref_min_score, ref_max_score)`` of a named dataset: the mean episode
    returns of random and expert policies in the exported reward (the per-step success flag),
    from the dataset card; ``None`` for data without a recipe or without measured scores."""
    from laeo_data import recipes
    from laeo_data.reference_scores import reference_scores

    name, version = dataset.name, dataset.metadata.get("dataset_version")
    try:
        recipe = recipes.get_recipe(name, version)
        scores = reference_scores(recipe)
    except (KeyError, ValueError, TypeError):
        return None
    if scores.random_return is None or scores.expert_return is None:
        return None
    return float(scores.random_return), float(scores.expert_return)


def _add_reference_returns(kwargs: dict[str, Any], dataset: Dataset, env: Any) -> None:
    """Fill Minari's reference returns from the dataset card unless the caller chose them.

    Minari records them only with an evaluation env, so the dataset's own registered env is
    named as ``eval_env`` when the caller passes neither ``env`` nor ``eval_env``."""
    if {"ref_min_score", "ref_max_score", "expert_policy"} & set(kwargs):
        return
    returns = reference_returns(dataset)
    if returns is None:
        return
    if env is None and "eval_env" not in kwargs:
        if dataset.env_id not in gym.registry:
            return
        kwargs["eval_env"] = dataset.env_id
    kwargs["ref_min_score"], kwargs["ref_max_score"] = returns


def _leaves(obs: Any, prefix: str = "") -> list[tuple[str, np.ndarray]]:
    if isinstance(obs, Mapping):
        out = []
        for key in sorted(obs):
            out.extend(_leaves(obs[key], f"{prefix}{key}/"))
        return out
    return [(prefix.rstrip("/"), np.asarray(obs))]


def _split_observation(
    obs: Any, observation_key: str | None, t1: int, infos: Mapping[str, Any]
) -> tuple[np.ndarray, np.ndarray | None]:
    """(states (T+1, d), images (T+1, H, W, C) or None) from one Minari episode."""
    if observation_key is not None:
        if not isinstance(obs, Mapping) or observation_key not in obs:
            raise DatasetError(f"observation_key {observation_key!r} not in the observations")
        obs = obs[observation_key]
    leaves = _leaves(obs)
    images = [a for _k, a in leaves if a.dtype == np.uint8 and a.ndim == 4]
    states = [
        a.reshape(t1, -1).astype(np.float32)
        for _k, a in leaves
        if not (a.dtype == np.uint8 and a.ndim == 4)
    ]
    if len(images) > 1:
        raise DatasetError("observations hold several images; pick one with observation_key")
    if not states and "state" in infos:
        states = [np.asarray(infos["state"], dtype=np.float32).reshape(t1, -1)]
    state = np.concatenate(states, axis=1) if states else np.zeros((t1, 0), np.float32)
    return state, (images[0] if images else None)


def _success_flags(ep: Any, success_key: str | None, t1: int) -> np.ndarray:
    infos = ep.infos or {}
    keys = [success_key] if success_key else ["is_success", "success"]
    for key in keys:
        if key in infos and len(infos[key]) == t1:
            return np.asarray(infos[key], dtype=bool)
    if success_key:
        raise DatasetError(f"success_key {success_key!r} not in the episode infos")
    return np.concatenate([[False], np.asarray(ep.rewards) > 0])


def import_minari(
    source: str | Any,
    path: str | os.PathLike[str] | None = None,
    *,
    val_fraction: float = 0.1,
    num_success_examples: int = 200,
    seed: int = 0,
    observation_key: str | None = None,
    success_key: str | None = None,
    success_examples: SuccessExamples | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> Dataset:
    """Read a Minari dataset (id or ``MinariDataset``) into a laeo :class:`Dataset`.

    Args:
        source: a Minari dataset id (looked up in ``$MINARI_DATASETS_PATH``) or a loaded dataset.
        path: if given, also write the result in our format there (atomically) and return the
            loaded file.
        val_fraction: share of episodes for val (every ``round(1/val_fraction)``-th episode)
            when the data carry no ``laeo_split`` episode metadata.
        num_success_examples: pool size when the examples are pooled from successful states
            (used when the dataset has no laeo sidecar and ``success_examples`` is not given).
        seed: shuffles that pool.
        observation_key, success_key: choose the observation leaf / success info for foreign data.
        success_examples: use these instead of a sidecar or a pool.
        metadata: extra metadata (overrides what is derived).
    """
    minari = require_minari()
    if isinstance(source, str):
        try:
            mds = minari.load_dataset(source)
        except (FileNotFoundError, ValueError) as err:  # unknown or malformed id
            root = os.environ.get("MINARI_DATASETS_PATH") or "~/.minari/datasets"
            raise DatasetError(
                f"cannot open Minari dataset {source!r} ({err})",
                path=root,
                fix="check the id (`minari list local`) and $MINARI_DATASETS_PATH",
            ) from None
    else:
        mds = source
    storage = mds.storage
    raw_meta = storage.metadata
    laeo_meta: dict[str, Any] = {}
    if isinstance(raw_meta.get("laeo"), str):
        laeo_meta = json.loads(raw_meta["laeo"])
    indices = list(mds.episode_indices)
    ep_meta = list(storage.get_episode_metadata(indices))
    episodes: dict[str, list[dict[str, Any]]] = {"train": [], "val": []}
    every = round(1 / val_fraction) if val_fraction > 0 else 0
    for i, (ep, em) in enumerate(zip(mds.iterate_episodes(indices), ep_meta, strict=True)):
        t1 = len(ep.actions) + 1
        infos = ep.infos or {}
        state, image = _split_observation(ep.observations, observation_key, t1, infos)
        out: dict[str, Any] = {
            "observations": state,
            "actions": np.asarray(ep.actions, dtype=np.float32).reshape(t1 - 1, -1),
            "success": _success_flags(ep, success_key, t1),
        }
        if image is not None:
            out["images"] = image
        for key in ("qpos", "qvel"):
            if key in infos and len(infos[key]) == t1:
                out[key] = np.asarray(infos[key], dtype=np.float64)
        if em.get("seed") is not None:
            out["reset_seed"] = int(em["seed"])
        if "laeo_policy_params" in em:
            out["policy_params"] = np.asarray(em["laeo_policy_params"], dtype=np.float64)
        split = em.get("laeo_split")
        if isinstance(split, bytes):
            split = split.decode()
        if split not in ("train", "val"):
            split = "val" if every and i % every == every - 1 else "train"
        episodes[split].append(out)
    if not episodes["train"]:
        raise DatasetError(f"Minari dataset {mds.spec.dataset_id!r} has no training episodes")
    names = tuple(laeo_meta.get("policy_param_names") or ())
    train = _concat(episodes["train"], names)
    val = _concat(episodes["val"], names) if episodes["val"] else None

    if success_examples is None:
        success_examples = _read_sidecar(Path(storage.data_path) / SIDECAR)
    if success_examples is None:
        success_examples = _pool_examples(train, num_success_examples, seed, mds)
    meta: dict[str, Any] = {k: v for k, v in laeo_meta.items() if k != "policy_param_names"}
    if not meta:
        spec = mds.env_spec
        meta = {
            "dataset_name": mds.spec.dataset_id.replace("/", "_"),
            "env_id": spec.id if spec is not None else None,
            "env_kwargs": dict(spec.kwargs) if spec is not None else None,
            "success_examples_judged_by": (f"successful states pooled from the data (seed {seed})"),
        }
    # Provenance goes under a key the content hash leaves out: the round trip keeps the hash.
    meta[PROVENANCE_KEY] = {"minari_dataset_id": mds.spec.dataset_id}
    meta.update(metadata or {})
    if path is not None:
        from laeo_data import format as fmt  # h5py stays inside laeo_data.format

        # val=None writes the empty val split exactly as the original writer did.
        written = fmt.write_dataset(
            path, train=train, val=val, success_examples=success_examples, metadata=meta
        )
        return fmt.load_dataset_file(written)
    return Dataset(
        train=train,
        val=val if val is not None else _empty_like(train),
        success_examples=success_examples,
        metadata=meta,
    )


def _concat(episodes: list[dict[str, Any]], names: tuple[str, ...]) -> Split:
    split = concat_episodes(episodes)
    if split.policy_params is not None:
        split.policy_param_names = names
    return split


def _empty_like(split: Split) -> Split:
    def empty(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.zeros((0, *a.shape[1:]), dtype=a.dtype)

    return Split(
        observations=empty(split.observations),
        actions=empty(split.actions),
        success=empty(split.success),
        lengths=np.zeros(0, np.int64),
        images=empty(split.images),
        qpos=empty(split.qpos),
        qvel=empty(split.qvel),
        reset_seeds=empty(split.reset_seeds),
        policy_params=empty(split.policy_params),
        policy_param_names=split.policy_param_names,
    )


def _read_sidecar(path: Path) -> SuccessExamples | None:
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise DatasetError(
            f"cannot read the laeo success-example sidecar ({err})",
            path=path,
            fix="export the dataset again (laeo-data export-minari)",
        ) from None
    if "observations" not in arrays:
        raise DatasetError("the sidecar holds no 'observations'", path=path)
    judged = arrays.get("judged_by")
    return SuccessExamples(
        judged_by=None if judged is None else str(judged),
        observations=arrays["observations"].astype(np.float32),
        images=arrays.get("images"),
        source_episode=arrays.get("source_episode"),
        source_step=arrays.get("source_step"),
        source_split=arrays.get("source_split"),
    )


def _pool_examples(train: Split, n: int, seed: int, mds: Any) -> SuccessExamples:
    """Every successful observation, shuffled with ``seed``, first ``n`` kept (as a recipe builds its pool)."""
    rows = np.flatnonzero(train.success)
    if len(rows) == 0:
        raise DatasetError(
            f"Minari dataset {mds.spec.dataset_id!r} has no successful states to use as success "
            "examples",
            fix="pass success_examples=..., or success_key= naming the info flag",
        )
    rows = rows[np.random.default_rng(seed).permutation(len(rows))][:n]
    episode = np.searchsorted(train.obs_starts, rows, side="right") - 1
    return SuccessExamples(
        observations=train.observations[rows],
        images=None if train.images is None else np.asarray(train.images[rows]),
        source_episode=episode.astype(np.int64),
        source_step=(rows - train.obs_starts[episode]).astype(np.int64),
        source_split=np.array(["train"] * len(rows)),
    )


__all__ = [
    "PROVENANCE_KEY",
    "check_dataset_id",
    "export_minari",
    "import_minari",
    "minari_dataset_id",
    "require_minari",
]
