"""What every benchmark JSON records about the machine: CPU model and count, the JAX backend and
device, and the measured f32 and bf16-in/f32-out matmul peaks.

Benchmarks from different machines differ mostly by these numbers (an Intel CPU with AMX runs
bf16 matmuls ~5x its f32 rate, an AVX512-BF16 EPYC ~2x, others not faster at all), so each result
file carries them: ``{"machine": machine_record(), ...}``.
"""

from __future__ import annotations

import functools
import os
import platform
import time
from typing import Any

from laeo_algo.dtype_choice import cpu_features, cpu_model
from laeo_algo.parallel import available_cores

DTYPES = ("float32", "bfloat16")


def matmul_peak(dtype: str, n: int = 2048, seconds: float = 2.0) -> float:
    """Best GFLOP/s of an n^3 product over repeated timings: f32, or bf16 in / f32 out."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    if dtype == "bfloat16":
        a = a.astype(jnp.bfloat16)
    f = jax.jit(
        lambda x: jax.lax.dot_general(
            x, x, (((1,), (0,)), ((), ())), preferred_element_type=jnp.float32
        )
    )
    f(a).block_until_ready()
    best, t_end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t = time.perf_counter()
        f(a).block_until_ready()
        best = max(best, 2 * n**3 / (time.perf_counter() - t) / 1e9)
    return best


@functools.lru_cache(maxsize=4)
def _measured_peaks(n: int, seconds: float) -> tuple[float, float]:
    return tuple(matmul_peak(dt, n, seconds) for dt in DTYPES)  # type: ignore[return-value]


def machine_record(
    peaks: dict[str, float] | None = None, *, n: int = 1024, seconds: float = 1.0
) -> dict[str, Any]:
    """CPU model and count, JAX backend/device/version and the matmul peaks (GFLOP/s).

    ``peaks``: already measured ones (bench_train measures its own at 2048^3); otherwise each
    dtype is timed for ``seconds`` at ``n``^3, once per process (later calls reuse it).
    """
    import jax

    if peaks is None:
        f32, bf16 = _measured_peaks(n, seconds)
        peaks, how = {"float32": f32, "bfloat16": bf16}, f"{n}^3, best of {seconds:g} s each"
    else:
        how = "measured by the benchmark itself"
    return {
        "cpu_model": cpu_model(),
        "cpu_matmul_flags": cpu_features(),
        "cpu_count": os.cpu_count(),
        "usable_cores": len(available_cores()),
        "jax_backend": jax.default_backend(),
        "jax_device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        "platform": platform.platform(),
        "matmul_peak_gflop_per_s": dict(peaks),
        "bf16_over_f32_peak": peaks["bfloat16"] / peaks["float32"] if peaks["float32"] else None,
        "matmul_peak_how": how,
        "load_average": os.getloadavg(),
    }
