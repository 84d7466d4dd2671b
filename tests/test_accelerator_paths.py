"""The GPU code paths of the ``paper`` preset, run on the CPU: they compile, and they agree with
the CPU paths on small inputs.

On a GPU the paper preset (``conv_impl="auto"``; ``compute_dtype`` bf16, which "auto" picks
where bf16 matmuls are faster, as on every recent GPU) runs the conv torso as
``lax.conv_general_dilated`` in bf16 (:func:`laeo_algo.networks.conv_xla`); on the CPU
``conv_impl="auto"`` picks the im2col torso, kept in f32 whatever the compute dtype. CI has no GPU, so these tests run the GPU program
(xla + bf16) on the CPU and compare it with the CPU program (im2col + f32) from identical
parameters and inputs. Also here: the jax pin and the ``cuda`` extra's pin stay equal.

Tolerances. bf16 keeps 8 significant bits (unit roundoff 2^-8 = 0.4% per operand); after
the torso's three convolutions and the heads' three matmuls the errors add up to ~1% of a
layer's spread. Deviations are measured as ``max |gpu - cpu| / std(cpu)`` over a tensor
(batch 4: torso features 2.7%, critic scores 2.2% images / 0.7% states, actor mean and std
1.3-2.7% images / 0.9% states); the bounds below leave 2-3x margin. Every number below was
measured identically (to 3-4 significant digits) on three CPU paths: an AMD EPYC with AVX2
only, an AMD EPYC with avx512_bf16 (native), and the same machine under
``XLA_FLAGS=--xla_cpu_max_isa=AVX2``. That is expected: the deviation is bf16's rounding of the
operands (round to nearest even of the same f32 values, on every CPU); the CPU changes only the
order of the f32 accumulation, which moves these outputs by ~1e-6 of their spread.
"""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from algo_helpers import import_benchmark
from jax.flatten_util import ravel_pytree

from laeo_algo import networks
from laeo_algo.agents.base import DataSpec, TrainState, run_steps
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.networks import NATURE_TORSO, ConvTorso
from laeo_algo.registry import get_config
from laeo_algo.sampling import DeviceData

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow

ROOT = Path(__file__).resolve().parents[1]

#: max |gpu - cpu| / std(cpu) of forward outputs (measured on the three CPU paths of the module
#: docstring: 2.7% images, 0.9% states).
FORWARD_TOL = {"image": 0.06, "state": 0.03}
#: Losses and metrics after one update: |gpu - cpu| <= rel * |cpu| + abs (measured on the three
#: CPU paths: critic and actor losses within 0.07%, logits within 1.5e-3 of values near 0).
LOSS_RTOL, LOSS_ATOL = 0.01, 5e-3
#: Adam's first moment after one step is (1 - b1) * gradient: its RMS deviation relative to the
#: CPU gradient's RMS, per network (measured on the three CPU paths: critic 2.7% states / 5.1%
#: images, actor 7.1% / 8.7%); and the fraction of parameters whose first Adam step
#: (+-lr * sign(gradient)) goes the same way (measured 99.1-99.8%: the rest are gradients near
#: zero whose sign bf16 flips).
GRAD_RMS_TOL = 0.2
SIGN_AGREEMENT_MIN = 0.97

# The two programs compared: what "auto" + bf16 gives on a GPU, and what it gives on the CPU.
GPU_PATH = {"conv_impl": "xla", "compute_dtype": "bfloat16"}
CPU_PATH = {"conv_impl": "im2col", "compute_dtype": "float32"}


# --------------------------------------------------------------------------- install pins
def _pin(requirements: list[str], dist: str) -> str:
    """The exact version ``dist==V`` (or ``dist[extra]==V``) pins in ``requirements``."""
    for req in requirements:
        name, sep, version = req.partition("==")
        if sep and name.split("[")[0].strip() == dist:
            return version.strip()
    raise AssertionError(f"no exact pin of {dist} in {requirements}")


def test_jax_pin_equals_cuda_extra_pin_and_installed_jax() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pinned = _pin(project["dependencies"], "jax")
    cuda = project["optional-dependencies"]["cuda"]
    assert any(req.startswith("jax[cuda12]==") for req in cuda), cuda
    assert _pin(cuda, "jax") == pinned, "move the cuda extra's jax[cuda12] pin with the jax pin"
    assert importlib.metadata.version("jax") == pinned == jax.__version__


# --------------------------------------------------------------------------- helpers
def synthetic_data(is_image: bool) -> DeviceData:
    """Random episodes (64x64x3 uint8 images or 25-d states, 4-d actions, 6 examples) on the
    device: ``bench_train``'s synthetic data, small."""
    return import_benchmark("bench_train").synthetic_data(is_image, episodes=12, horizon=8, n_ex=6)


def paper_agents(data: DeviceData, batch: int = 4) -> tuple[LAEOAgent, LAEOAgent]:
    """The paper preset's (GPU path, CPU path) agents, a tiny batch."""
    spec = DataSpec.from_data(data)
    sizes = {"batch_size": batch, "image_batch_size": batch}
    return tuple(  # type: ignore[return-value]
        LAEOAgent(get_config("paper", **sizes, **path), spec) for path in (GPU_PATH, CPU_PATH)
    )


def deviation(x: Any, ref: Any) -> float:
    """``max |x - ref| / std(ref)``."""
    x, ref = np.asarray(x, np.float64), np.asarray(ref, np.float64)
    return float(np.max(np.abs(x - ref)) / np.std(ref))


def flat(tree: Any) -> np.ndarray:
    """All leaves of a pytree as one float64 vector."""
    return np.asarray(ravel_pytree(tree)[0], np.float64)


def copy_state(state: TrainState) -> TrainState:
    """A copy (``run_steps`` donates its state argument)."""
    return jax.tree_util.tree_map(jnp.copy, state)


# --------------------------------------------------------------------------- conv_impl="auto"
@pytest.mark.parametrize(("backend", "has_conv"), [("cpu", False), ("gpu", True)])
def test_auto_conv_impl_follows_the_backend(
    monkeypatch: pytest.MonkeyPatch, backend: str, has_conv: bool
) -> None:
    monkeypatch.setattr(networks.jax, "default_backend", lambda: backend)
    torso = ConvTorso(NATURE_TORSO, impl="auto", compute_dtype="bfloat16")
    images = jnp.zeros((2, 64, 64, 3), jnp.uint8)
    params = jax.eval_shape(torso.init, jax.random.PRNGKey(0), images)
    # A fresh function per backend: jit must trace it anew under the patched backend.
    text = jax.jit(lambda p, x: torso.apply(p, x)).lower(params, images).as_text()
    assert ("convolution" in text) is has_conv
    # On xla the torso takes the compute dtype (bf16 convolutions); im2col stays f32 on the CPU.
    assert ("convolution" in text and "bf16" in text) is has_conv
    assert get_config("paper").conv_impl == "auto"


def test_paper_torso_gpu_path_matches_cpu_path() -> None:
    # The paper's torso alone (the cheap check of the fast lane; the whole networks below).
    images = synthetic_data(True).obs[:4]
    # Parameters do not depend on the implementation; initialising through xla compiles less.
    params = jax.jit(ConvTorso(NATURE_TORSO, "xla").init)(jax.random.PRNGKey(0), images)

    def features(impl: str, dtype: str) -> jax.Array:
        return jax.jit(ConvTorso(NATURE_TORSO, impl, dtype).apply)(params, images)  # type: ignore[arg-type]

    gpu, cpu = features("xla", "bfloat16"), features("im2col", "float32")
    assert gpu.shape == cpu.shape == (4, 8 * 8 * 64) and gpu.dtype == jnp.float32
    assert deviation(gpu, cpu) < FORWARD_TOL["image"], deviation(gpu, cpu)
    assert not np.array_equal(gpu, cpu), "the bf16 program computed exactly f32"


# --------------------------------------------------------------------------- forward values
@pytest.mark.parametrize(
    "kind",
    # Three paper torsos (images) or the paper's 1024-wide heads compiled twice: ~5-40 s on
    # the shared 2-core machine.
    [pytest.param(kind, marks=pytest.mark.slow) for kind in ("image", "state")],
)
def test_paper_forward_gpu_path_matches_cpu_path(kind: str) -> None:
    data = synthetic_data(kind == "image")
    gpu, cpu = paper_agents(data)
    params = jax.jit(gpu.init)(jax.random.PRNGKey(0)).params
    obs, actions, future = data.obs[:4], data.actions[:4], data.obs[4:8]

    def forward(agent: LAEOAgent) -> tuple[jax.Array, jax.Array, jax.Array]:
        scores = agent.critic.apply(params["critic"], obs, actions, future)
        dist = agent.actor.apply(params["actor"], obs)
        return scores, dist.mean, dist.std

    out_gpu, out_cpu = jax.jit(lambda: forward(gpu))(), jax.jit(lambda: forward(cpu))()
    names = ("critic scores", "actor mean", "actor std")
    for name, a, b in zip(names, out_gpu, out_cpu, strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype == jnp.float32
        assert np.all(np.isfinite(a)), name
        assert deviation(a, b) < FORWARD_TOL[kind], (name, deviation(a, b))
        assert not np.array_equal(a, b), f"{name}: the bf16 program computed exactly f32"


# --------------------------------------------------------------------------- one update step
def _update_matches(kind: str) -> None:
    data = synthetic_data(kind == "image")
    gpu, cpu = paper_agents(data)
    state0 = jax.jit(gpu.init)(jax.random.PRNGKey(0))
    s_gpu, m_gpu = run_steps(gpu, copy_state(state0), data, 1)
    s_cpu, m_cpu = run_steps(cpu, copy_state(state0), data, 1)
    assert set(m_gpu) == set(m_cpu)
    for name in m_cpu:
        a, b = float(m_gpu[name][0]), float(m_cpu[name][0])
        assert np.isfinite(a), name
        assert abs(a - b) <= LOSS_RTOL * abs(b) + LOSS_ATOL, (name, a, b)
    lr = cpu.config.critic_lr
    for net in ("critic", "actor"):
        # Gradients, read off Adam's first moment (the same for both programs up to bf16).
        mu_gpu, mu_cpu = (flat(s.opt_state[net][0].mu) for s in (s_gpu, s_cpu))
        rms = np.sqrt(np.mean((mu_gpu - mu_cpu) ** 2)) / np.sqrt(np.mean(mu_cpu**2))
        assert rms < GRAD_RMS_TOL, (net, rms)
        # Updated parameters: the first Adam step moves each by about +-lr, the same way.
        deltas = [flat(s.params[net]) - flat(state0.params[net]) for s in (s_gpu, s_cpu)]
        assert np.max(np.abs(deltas[0] - deltas[1])) <= 2.001 * lr
        agree = np.mean(np.sign(deltas[0]) == np.sign(deltas[1]))
        assert agree >= SIGN_AGREEMENT_MIN, (net, agree)
    assert int(s_gpu.step) == int(s_cpu.step) == 1


@pytest.mark.slow  # compiles the paper networks' update twice (~6-30 s on the 2-core machine)
def test_paper_update_gpu_path_matches_cpu_path_states() -> None:
    # State observations: the same comparison is bf16 vs f32 matmuls (there is no torso).
    _update_matches("state")


@pytest.mark.slow  # compiles the paper torso's update twice (~20 s on the 2-core machine)
def test_paper_update_gpu_path_matches_cpu_path_images() -> None:
    _update_matches("image")
