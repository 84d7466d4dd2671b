"""``compute_dtype="auto"``: the matmul input precision this machine trains faster in.

The agents' presets say ``compute_dtype="auto"``; it is resolved to ``"float32"`` or
``"bfloat16"`` where a run starts (:func:`laeo_algo.fit`, an agent's construction, a
:class:`~laeo_algo.cem.CEMPolicy`, :func:`laeo_algo.load_agent`), never at import or config
creation, and the concrete dtype is what the trained agent's config and its checkpoints record
(so a checkpoint reloads with the same numerics anywhere; the networks never see ``"auto"``).

The rule (docs/algorithm.md, "Choosing the compute dtype"): bf16 inputs with f32 accumulation
(:func:`laeo_algo.networks.matmul`) are chosen when their measured rate at the run's shapes
beats f32 by :data:`BF16_MARGIN`; otherwise f32. The measurement times one training-shaped
product, ``(batch, hidden) @ (hidden, hidden)`` forward and both backward GEMMs, jitted, both
dtypes interleaved over a few rounds (well under a second), once per machine: the ratio is
cached as JSON in :func:`cache_dir` (``$LAEO_CACHE_DIR``, else ``$XDG_CACHE_HOME/laeo``, else
``~/.cache/laeo``), keyed by backend, device kind, CPU model, jax version and shapes (a ratio
measured while the machine is busy is used but not cached). The choice is printed once per
process and shape on stderr. ``LAEO_COMPUTE_DTYPE=float32|bfloat16`` forces
it without measuring (reproducible runs, the test suite).

This module imports no JAX at import time (``laeo_algo.cem_config`` validates with it).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from laeo_algo.parallel import available_cores
from laeo_data import fileio

#: What a config's ``compute_dtype`` may say: ``"auto"`` or a concrete dtype.
ComputeDtypeSetting = Literal["auto", "float32", "bfloat16"]
#: The concrete dtypes the networks compute in.
CONCRETE_DTYPES: tuple[str, ...] = ("float32", "bfloat16")
SETTINGS: tuple[str, ...] = ("auto", *CONCRETE_DTYPES)

#: Forces the choice of ``"auto"`` without measuring: ``float32`` or ``bfloat16``.
COMPUTE_DTYPE_ENV = "LAEO_COMPUTE_DTYPE"
#: Where the measurement cache lives (default ``$XDG_CACHE_HOME/laeo`` or ``~/.cache/laeo``).
CACHE_DIR_ENV = "LAEO_CACHE_DIR"
DEFAULT_CACHE_DIR = "~/.cache/laeo"
CACHE_FILE = "compute_dtype.json"
CACHE_FORMAT = "laeo.compute_dtype"
CACHE_VERSION = 1

#: bf16 is chosen only when its matmul rate is at least this multiple of f32's. The GEMM is the
#: part of a training step bf16 speeds up; casts, the row-major copies of the bf16 backward and
#: the f32 rest of the step (optimiser, losses, sampling) do not, so a GEMM gain under ~15%
#: leaves next to nothing per step (small image: 1.11x end to end where the GEMM alone gave
#: more), while bf16 still rounds the inputs. Below the margin f32 is the better trade.
BF16_MARGIN = 1.15


def check_setting(value: Any, field: str = "compute_dtype") -> None:
    """Raise a ``ValueError`` naming the allowed values unless ``value`` is one of them."""
    if value not in SETTINGS:
        raise ValueError(
            f"{field} must be one of {', '.join(repr(s) for s in SETTINGS)} ('auto': the "
            f"faster on this machine, see laeo_algo.dtype_choice), got {value!r}"
        )


def cache_dir() -> Path:
    """Where the measured choices are cached: ``$LAEO_CACHE_DIR``, else ``$XDG_CACHE_HOME/laeo``,
    else ``~/.cache/laeo`` (not created here)."""
    override = os.environ.get(CACHE_DIR_ENV)
    if override:
        return Path(override).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() / "laeo") if xdg else Path(DEFAULT_CACHE_DIR).expanduser()


def cache_path() -> Path:
    """The cache file (:func:`cache_dir` / ``compute_dtype.json``)."""
    return cache_dir() / CACHE_FILE


@functools.lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name: ``lscpu``'s "Model name", else /proc/cpuinfo's "model name", else
    :func:`platform.processor` (``"unknown"`` when nothing says)."""
    try:
        out = subprocess.run(
            ["lscpu"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
            env={**os.environ, "LC_ALL": "C"},
        ).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    for source, label in ((out, "Model name"), (_read_text("/proc/cpuinfo"), "model name")):
        for line in source.splitlines():
            key, sep, value = line.partition(":")
            if sep and key.strip() == label and value.strip():
                return value.strip()
    return platform.processor() or "unknown"


#: The CPU flags that decide a bf16 GEMM's speed (AMX tiles, AVX512-BF16, or neither: XLA then
#: converts bf16 in software and bf16 runs slower than f32).
MATMUL_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_fp16", "amx_tile", "amx_bf16")


@functools.lru_cache(maxsize=1)
def cpu_features() -> str:
    """The :data:`MATMUL_FLAGS` this CPU has (from /proc/cpuinfo), comma-separated ("" if
    unknown): two machines of one model name can expose different ones (virtual machines)."""
    for line in _read_text("/proc/cpuinfo").splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == "flags":
            have = set(value.split())
            return ",".join(f for f in MATMUL_FLAGS if f in have)
    return ""


def _read_text(path: str) -> str:
    try:
        return Path(path).read_text(errors="replace")
    except OSError:
        return ""


def machine_key(rows: int, width: int) -> str:
    """The cache key of a measurement at ``(rows, width) @ (width, width)`` on this machine:
    backend, device kind, CPU model and matmul flags, usable cores, jax version and the shape."""
    import jax

    device = jax.devices()[0]
    # The usable cores too: a worker pinned to one core (laeo_algo.parallel) can see another
    # ratio than a process on every core.
    return (
        f"{jax.default_backend()}|{device.device_kind}|{cpu_model()} [{cpu_features()}]"
        f"|{len(available_cores())} cores"
        f"|jax {jax.__version__}|{rows}x{width}x{width}"
    )


def choose(ratio: float, margin: float = BF16_MARGIN) -> str:
    """The dtype a measured ``ratio`` (bf16 matmul rate / f32 rate) picks: bf16 from ``margin``."""
    return "bfloat16" if math.isfinite(ratio) and ratio >= margin else "float32"


def measure_ratio(
    rows: int, width: int, *, rounds: int = 3, sample_seconds: float = 0.02
) -> tuple[float, dict[str, float]]:
    """bf16-in/f32-accumulate rate over f32 rate of one training-shaped product on this backend.

    ``(rows, width) @ (width, width)`` through :func:`laeo_algo.networks.matmul`, forward and
    both backward GEMMs (the gradient of ``0.5 * sum(y**2)``, so the cotangent is a real
    matrix), jitted. After compiling both, each timed sample runs enough calls to last about
    ``sample_seconds``; the dtypes alternate within ``rounds`` rounds (order swapped every
    round) so a load change hits both; the best sample of each is kept. Returns ``(ratio,
    {"float32_s": .., "bfloat16_s": ..})`` seconds per call.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    from laeo_algo.networks import matmul

    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.standard_normal((rows, width), dtype=np.float32))
    w = jnp.asarray(rng.standard_normal((width, width), dtype=np.float32) / math.sqrt(width))

    def program(dtype: str) -> Callable[[Any, Any], Any]:
        def loss(a: Any, b: Any) -> Any:
            y = matmul(a, b, dtype)  # type: ignore[arg-type]
            return 0.5 * jnp.sum(y * y)

        return jax.jit(jax.grad(loss, argnums=(0, 1)))

    progs = {dt: program(dt) for dt in CONCRETE_DTYPES}
    for f in progs.values():
        jax.block_until_ready(f(x, w))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(progs["float32"](x, w))
    one = max(time.perf_counter() - t0, 1e-6)
    reps = int(min(max(math.ceil(sample_seconds / one), 1), 200))
    best = {dt: math.inf for dt in CONCRETE_DTYPES}
    for r in range(max(rounds, 1)):
        order = CONCRETE_DTYPES if r % 2 == 0 else CONCRETE_DTYPES[::-1]
        for dt in order:
            t0 = time.perf_counter()
            out = None
            for _ in range(reps):
                out = progs[dt](x, w)
            jax.block_until_ready(out)
            best[dt] = min(best[dt], (time.perf_counter() - t0) / reps)
    ratio = best["float32"] / max(best["bfloat16"], 1e-12)
    return ratio, {f"{dt}_s": best[dt] for dt in CONCRETE_DTYPES}


@dataclass(frozen=True)
class DtypeChoice:
    """What ``"auto"`` resolved to and why.

    ``source``: ``"env"`` (forced by :data:`COMPUTE_DTYPE_ENV`), ``"cache"`` or ``"measured"``;
    ``ratio``: the bf16/f32 matmul rate ratio (``None`` when forced); ``cache``: the cache file
    (``None`` when forced or when it could not be written).
    """

    dtype: str
    source: str
    ratio: float | None
    rows: int
    width: int
    cache: Path | None
    #: Why a measured ratio was not cached (the machine was busy), else ``None``.
    not_cached: str | None = None

    def describe(self) -> str:
        """One line: the choice, the measured ratio, where it is cached."""
        shape = f"{self.rows}x{self.width}x{self.width}"
        if self.source == "env":
            return f"laeo_algo: compute_dtype 'auto' -> {self.dtype} (${COMPUTE_DTYPE_ENV})"
        where = f"cached in {self.cache}" if self.cache is not None else "not cached"
        if self.not_cached:
            where += f": {self.not_cached}, measured again next time"
        how = "measured now" if self.source == "measured" else "measured before"
        return (
            f"laeo_algo: compute_dtype 'auto' -> {self.dtype}: bf16 matmuls {self.ratio:.2f}x "
            f"the f32 rate at {shape} here (bf16 from {BF16_MARGIN:.2f}x; {how}, {where}; "
            f"{COMPUTE_DTYPE_ENV}=float32|bfloat16 forces one)"
        )


#: This process's choices by cache key: each is measured or read once and printed once.
_CHOSEN: dict[str, DtypeChoice] = {}


def forced_dtype() -> str | None:
    """The dtype :data:`COMPUTE_DTYPE_ENV` forces (``None``: unset, measure)."""
    value = os.environ.get(COMPUTE_DTYPE_ENV, "").strip()
    if not value or value == "auto":
        return None
    if value not in CONCRETE_DTYPES:
        raise ValueError(
            f"${COMPUTE_DTYPE_ENV} must be 'float32' or 'bfloat16' (or unset, or 'auto', to "
            f"measure), got {value!r}"
        )
    return value


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def machine_busy() -> str | None:
    """Why a measurement now would be unrepresentative (the 1-minute load average above the
    machine's cores), or ``None`` when the machine is quiet enough to cache it. The whole
    machine's cores, not this process's: the load is the whole machine's, and two pinned
    one-core workers (``--jobs 2``) load a 2-core machine to 2 without making it busy."""
    load, cores = _load(), os.cpu_count() or 1
    if load is not None and load > cores:
        return f"the machine was busy (load {load:.1f} on {cores} cores)"
    return None


def _read_cache(path: Path) -> dict[str, Any]:
    """The cache's entries; an unreadable or foreign file counts as empty (it is remeasured)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    ok = isinstance(doc, dict) and doc.get("format") == CACHE_FORMAT
    entries = doc.get("entries") if ok else None
    return entries if isinstance(entries, dict) and doc.get("version") == CACHE_VERSION else {}


def _cached_ratio(entry: Any) -> float | None:
    ratio = entry.get("ratio") if isinstance(entry, dict) else None
    if isinstance(ratio, int | float) and not isinstance(ratio, bool) and math.isfinite(ratio):
        return float(ratio) if ratio > 0 else None
    return None


def _write_cache(path: Path, key: str, entry: dict[str, Any]) -> Path | None:
    """Add ``entry`` under ``key`` (read-modify-write, atomic rename); ``None`` if unwritable."""
    try:
        with fileio.file_lock(path):
            entries = _read_cache(path)
            entries[key] = entry
            doc = {"format": CACHE_FORMAT, "version": CACHE_VERSION, "entries": entries}
            fileio.atomic_write(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    except OSError:
        return None
    return path


def choose_compute_dtype(rows: int, width: int, *, announce: bool = True) -> DtypeChoice:
    """What ``"auto"`` means for a ``(rows, width) @ (width, width)`` workload here.

    Forced by :data:`COMPUTE_DTYPE_ENV` if set; else this process's earlier choice; else the
    cached ratio of this machine and shape; else measured now (:func:`measure_ratio`) and
    cached unless :func:`machine_busy`. Printed on stderr the first time in a process
    (``announce``), unless forced.
    """
    rows, width = int(rows), int(width)
    if rows < 1 or width < 1:
        raise ValueError(f"rows and width must be >= 1, got {rows} and {width}")
    forced = forced_dtype()
    if forced is not None:
        return DtypeChoice(forced, "env", None, rows, width, None)
    key = machine_key(rows, width)
    if key in _CHOSEN:
        return _CHOSEN[key]
    path = cache_path()
    ratio = _cached_ratio(_read_cache(path).get(key))
    if ratio is not None:
        choice = DtypeChoice(choose(ratio), "cache", ratio, rows, width, path)
    else:
        ratio, seconds = measure_ratio(rows, width)
        entry = {
            "ratio": ratio,
            "dtype": choose(ratio),
            "margin": BF16_MARGIN,
            **seconds,
            "measured_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        busy = machine_busy()
        # A ratio measured while other programs share the cores can be far off (bf16 and f32
        # slow down unequally): use it for this process, keep it out of the cache.
        written = None if busy else _write_cache(path, key, {**entry, "load_average": _load()})
        choice = DtypeChoice(choose(ratio), "measured", ratio, rows, width, written, busy)
    _CHOSEN[key] = choice
    if announce:
        print(choice.describe(), file=sys.stderr, flush=True)
    return choice


def resolve_compute_dtype(setting: str = "auto", *, rows: int, width: int) -> str:
    """``setting`` as a concrete dtype: itself if concrete, else :func:`choose_compute_dtype`."""
    check_setting(setting)
    if setting != "auto":
        return setting
    return choose_compute_dtype(rows, width).dtype


def workload_shape(config: Any, is_image: bool = False) -> tuple[int, int]:
    """``(rows, width)`` of a config's dominant matmul: its batch and widest hidden layer."""
    rows = int(config.batch_for(is_image))
    widths = [
        int(w)
        for f in dataclasses.fields(config)
        if f.name.endswith("_hidden")
        for w in (getattr(config, f.name) or ())
    ]
    return rows, max(widths, default=256)


def resolve_config(config: Any, is_image: bool = False) -> Any:
    """``config`` with ``compute_dtype="auto"`` resolved for this machine and its shapes
    (:func:`workload_shape`); any other config is returned as it is."""
    if getattr(config, "compute_dtype", None) != "auto":
        return config
    rows, width = workload_shape(config, is_image)
    return config.replace(compute_dtype=resolve_compute_dtype("auto", rows=rows, width=width))


__all__ = [
    "BF16_MARGIN",
    "CACHE_DIR_ENV",
    "COMPUTE_DTYPE_ENV",
    "ComputeDtypeSetting",
    "DtypeChoice",
    "cache_dir",
    "check_setting",
    "choose",
    "choose_compute_dtype",
    "cpu_features",
    "cpu_model",
    "measure_ratio",
    "resolve_compute_dtype",
    "resolve_config",
    "workload_shape",
]
