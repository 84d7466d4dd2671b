"""Where experiment records live: the runner's results files and the studies' record store.

* The runner's files (:func:`run_experiments <laeo_algo.experiments.runner.run_experiments>`):
  ``OUT/SCALE/EXPERIMENT.json``, one payload per experiment (:func:`payload`) whose records
  are keyed by :func:`record_key`; any record on disk is reused by every experiment that
  plans the same evaluation, if it was measured on the dataset build in place (:func:`missing`).
* A study's :class:`RecordStore`: one JSON-lines file of records (one line each, written
  atomically), keyed by a fixed set of fields that include the dataset build's content sha256
  and the settings, so a rerun skips what is on file and an interrupted study resumes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from laeo_algo.experiments.report import read_payloads
from laeo_algo.experiments.specs import EXPERIMENTS, Cell, EvalTarget, Scale, settings_label
from laeo_algo.stats import SeedStats
from laeo_data.fileio import atomic_write, file_lock

#: The version of the runner's results files.
FORMAT_VERSION = 1


def record_key(fit_key: str, target: EvalTarget, scale: Scale) -> str:
    """Identifies one evaluation of one training run."""
    episodes = scale.episodes_for(target.policy)
    return f"{fit_key}|{target.label}|{target.policy}|e{episodes}@{scale.eval_seed}|m{scale.max_eval_steps}"


def results_path(out: str | os.PathLike[str], scale: str, experiment: str) -> Path:
    """The results file of one experiment at one scale: ``OUT/SCALE/EXPERIMENT.json``."""
    return Path(out) / scale / f"{experiment}.json"


def write_json(path: Path, payload: dict[str, Any]) -> None:
    """Write a results file atomically (1-space indented JSON, final newline)."""
    atomic_write(path, (json.dumps(payload, indent=1) + "\n").encode())


def load_records(out: Path, scale: str) -> dict[str, dict[str, Any]]:
    """Every record in the results files of a scale, by :func:`record_key` (first one wins)."""
    known: dict[str, dict[str, Any]] = {}
    for p in read_payloads(out, scale).values():
        for rec in p.get("records", []):
            known.setdefault(rec["key"], rec)
    return known


def missing(
    cell: Cell, scale: Scale, known: dict[str, dict[str, Any]], sha: str | None
) -> list[EvalTarget]:
    """The evaluations of ``cell`` with no record measured on the dataset build in place
    (content sha256 ``sha``; ``None``: not built, so no record counts). A record from another
    build of the dataset is recomputed, not reused."""
    fk = cell.fit_key(scale)
    return [
        t
        for t in cell.evals
        if sha is None
        or (rec := known.get(record_key(fk, t, scale))) is None
        or rec.get("dataset_sha256") != sha
    ]


def payload(name: str, scale: Scale, cells: list[Cell], known: dict[str, Any]) -> dict[str, Any]:
    """The results file of experiment ``name``: its spec, the planned rows and the records of
    ``known`` that its cells plan."""
    exp = EXPERIMENTS[name]
    records: list[dict[str, Any]] = []
    rows: list[str] = []  # table rows in the experiment's order
    row_seeds: dict[str, set[int]] = {}  # the seeds planned for each row
    for cell in cells:
        for target in cell.evals:
            row = cell.group if target.label == "default" else target.label
            if row not in rows:
                rows.append(row)
            row_seeds.setdefault(row, set()).add(cell.seed)
            rec = known.get(record_key(cell.fit_key(scale), target, scale))
            if rec is not None:
                records.append({**rec, "experiment": name, "group": cell.group, "row": row})
    return {
        "format_version": FORMAT_VERSION,
        "experiment": name,
        "number": exp.number,
        "title": exp.title,
        "claim": exp.claim,
        "claim_label": exp.claim_label,
        "methods": list(exp.methods),
        "rows": rows,
        "row_seeds": {row: len(seeds) for row, seeds in row_seeds.items()},
        "plot": exp.plot,
        "x_label": exp.x_label,
        "x_values": exp.x_values(scale),
        "scale": scale.to_dict(),
        "planned_records": sum(len(c.evals) for c in cells),
        "records": records,
    }


__all__ = [
    "FORMAT_VERSION",
    "RecordStore",
    "load_records",
    "missing",
    "payload",
    "record_key",
    "results_path",
    "seed_stats",
    "select_groups",
    "settings_label",
    "write_json",
]


def select_groups(cells_of: dict[str, list[Cell] | None], groups: list[str] | None) -> list[Cell]:
    """The cells of the rows named in ``groups`` (all cells if None); an unknown row is a
    ``KeyError`` naming the rows there are."""
    cells = [c for cs in cells_of.values() for c in cs or []]
    if groups is None:
        return cells
    known = list(dict.fromkeys(c.group for c in cells))
    unknown = [g for g in groups if g not in known]
    if unknown:
        raise KeyError(f"unknown row(s) {unknown} of these experiments; known: {known}")
    return [c for c in cells if c.group in groups]


class RecordStore:
    """A study's records: one JSON object per line in ``path``, keyed by the fields ``key``.

    Every :meth:`add` rewrites the file atomically under a lock (the lines already there byte
    for byte, then the new one), so concurrent writers never interleave and a killed one
    leaves the file as it was. Put the dataset build's content sha256 and the settings among
    the key fields: a rerun then skips only the records measured on the same build with the
    same settings (:meth:`has`), and an interrupted study resumes where it stopped.

    >>> store = RecordStore("runs.jsonl", ("dataset", "seed", "settings", "dataset_sha256"))  # doctest: +SKIP
    >>> if not store.has(rec): store.add(rec | measure(...))  # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike[str], key: Sequence[str]) -> None:
        if not key:
            raise ValueError("a record store needs at least one key field")
        self.path = Path(path)
        self.key_fields = tuple(key)

    def key_of(self, record: Mapping[str, Any]) -> tuple[Any, ...]:
        """The record's key; a record without one of the key fields is a ``ValueError``."""
        absent = [f for f in self.key_fields if f not in record]
        if absent:
            raise ValueError(
                f"a record of {self.path} lacks the key field(s) {absent} "
                f"(key: {list(self.key_fields)})"
            )
        return tuple(_hashable(record[f]) for f in self.key_fields)

    def records(self) -> list[dict[str, Any]]:
        """Every record on file, in file order (none when the file does not exist)."""
        if not self.path.exists():
            return []
        out = []
        for i, line in enumerate(self.path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(
                    f"{self.path} line {i} is not a JSON record ({err.msg}); fix or delete that "
                    "line to resume"
                ) from None
            if not isinstance(rec, dict):
                raise ValueError(f"{self.path} line {i} is not a JSON object; fix or delete it")
            out.append(rec)
        return out

    def keys(self) -> set[tuple[Any, ...]]:
        """The keys of every record on file."""
        return {self.key_of(r) for r in self.records()}

    def has(self, record: Mapping[str, Any]) -> bool:
        """Whether a record with ``record``'s key is on file."""
        return self.key_of(record) in self.keys()

    def add(self, record: Mapping[str, Any]) -> None:
        """Append one record (``sort_keys`` JSON on its own line), atomically."""
        self.key_of(record)  # never write a record that could not be found again
        line = json.dumps(dict(record), sort_keys=True, allow_nan=False) + "\n"
        with file_lock(self.path):
            old = self.path.read_bytes() if self.path.exists() else b""
            if old and not old.endswith(b"\n"):
                old += b"\n"
            atomic_write(self.path, old + line.encode())


def _hashable(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, _hashable(v)) for k, v in value.items()))
    return value


def seed_stats(
    records: Iterable[Mapping[str, Any]],
    by: Sequence[str],
    value: str | Callable[[Mapping[str, Any]], float] = "success_rate",
) -> dict[tuple[Any, ...], SeedStats]:
    """:class:`~laeo_algo.stats.SeedStats` of ``value`` (a field, or a function of a record)
    over the records of each group of equal ``by`` fields, each record one seed (its
    ``seed``), groups in sorted order and seeds in order within each."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in records:
        groups.setdefault(tuple(_hashable(r[f]) for f in by), []).append(r)
    get = value if callable(value) else (lambda r: r[value])
    out = {}
    for k in sorted(groups, key=repr):
        rs = sorted(groups[k], key=lambda r: r["seed"])
        out[k] = SeedStats.of([float(get(r)) for r in rs], [r["seed"] for r in rs])
    return out
