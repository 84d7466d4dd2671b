"""The suite's rounding bounds (tests/numerics.py): they hold for float32 forwards summed in
different orders, and they are tight enough that a wrong forward pass fails them."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numerics import assert_within, gamma, mlp_error_bound, mlp_exact, tanh_mlp_tolerance

pytestmark = pytest.mark.fast


def _mlp(rng: np.random.Generator, sizes: tuple[int, ...]):
    kernels = [rng.normal(size=(a, b)) / np.sqrt(a) * 2 for a, b in itertools.pairwise(sizes)]
    biases = [rng.normal(size=b) * 0.1 for b in sizes[1:]]
    return [k.astype(np.float32) for k in kernels], [b.astype(np.float32) for b in biases]


def _forward_f32(x, kernels, biases, order: str, squash: bool = True) -> np.ndarray:
    """tanh (``squash``) of the MLP in float32, each dot product summed forwards, backwards or
    pairwise."""
    h = x.astype(np.float32)
    for i, (k, b) in enumerate(zip(kernels, biases, strict=True)):
        terms = h[:, :, None] * k[None]  # (batch, in, out), exact products rounded once
        if order == "forward":
            out = np.zeros((h.shape[0], k.shape[1]), np.float32)
            for j in range(k.shape[0]):
                out = out + terms[:, j]
        elif order == "backward":
            out = np.zeros((h.shape[0], k.shape[1]), np.float32)
            for j in reversed(range(k.shape[0])):
                out = out + terms[:, j]
        else:
            out = terms.sum(axis=1, dtype=np.float32)  # numpy's pairwise summation
        h = out + b
        if i < len(kernels) - 1:
            h = np.maximum(h, np.float32(0))
    return np.tanh(h) if squash else h


def test_gamma_is_highams_bound() -> None:
    assert gamma(1) == pytest.approx(2.0**-24, rel=1e-6)
    assert gamma(256) > 256 * 2.0**-24
    with pytest.raises(ValueError):
        gamma(2**25)


def test_bound_holds_for_every_summation_order() -> None:
    rng = np.random.default_rng(0)
    kernels, biases = _mlp(rng, (12, 64, 64, 3))
    x = rng.normal(size=(32, 12)).astype(np.float32) * 3
    outs = {o: _forward_f32(x, kernels, biases, o) for o in ("forward", "backward", "pairwise")}
    tol = tanh_mlp_tolerance(x, kernels, biases)
    assert not np.array_equal(outs["forward"], outs["backward"])  # the orders really differ
    for a in outs.values():
        for b in outs.values():
            assert_within(a, b, tol, "two summation orders")
    # each order's pre-activation is within one side's bound of the exact one
    exact, bound = mlp_exact(x, kernels, biases), mlp_error_bound(x, kernels, biases)
    for order in ("forward", "backward", "pairwise"):
        assert_within(_forward_f32(x, kernels, biases, order, squash=False), exact, bound, order)


def test_a_wrong_forward_fails_the_bound() -> None:
    rng = np.random.default_rng(1)
    kernels, biases = _mlp(rng, (12, 64, 64, 3))
    x = rng.normal(size=(32, 12)).astype(np.float32)
    right = _forward_f32(x, kernels, biases, "pairwise")
    tol = tanh_mlp_tolerance(x, kernels, biases)
    shifted = _forward_f32(x + np.float32(0.05), kernels, biases, "pairwise")  # a wrong mean
    with pytest.raises(AssertionError, match="beyond the rounding bound"):
        assert_within(shifted, right, tol, "shifted input")
    wrong_bias = [b.copy() for b in biases]
    wrong_bias[-1][0] += np.float32(0.01)
    with pytest.raises(AssertionError, match="beyond the rounding bound"):
        assert_within(_forward_f32(x, kernels, wrong_bias, "pairwise"), right, tol, "bias")


def test_tolerance_probe_records_the_share_of_each_tolerance_used(tmp_path) -> None:
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "numerics.py").write_text((root / "tests" / "numerics.py").read_text())
    (tmp_path / "tests" / "test_probe_me.py").write_text(
        "import numpy as np\n"
        "from numerics import assert_within\n"
        "def test_it():\n"
        "    np.testing.assert_allclose(1.0 + 2e-7, 1.0, rtol=1e-6)\n"
        "    assert_within(np.array([1.5]), np.array([1.0]), 2.0)\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}  # not a worker
    env.update(PYTHONPATH=str(root / "tools"), TOLPROBE_OUT=str(tmp_path / "t.json"))
    subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "tolerance_probe", "-p", "no:cacheprovider",
         "-n", "0", "-o", "addopts=", str(tmp_path / "tests")],
        cwd=tmp_path, env=env, check=True, capture_output=True,
    )  # fmt: skip
    used = json.loads((tmp_path / "t.json.main").read_text())
    assert used["test_probe_me.py:4"] == pytest.approx(0.2, rel=1e-3)
    assert used["test_probe_me.py:5"] == pytest.approx(0.25)
