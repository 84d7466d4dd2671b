"""``laeo --help`` (and every subcommand's help) answers without importing JAX, and the lazy
``laeo_algo`` package still gives its public names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


# Runs the CLI the way ``python -m laeo_algo.cli ARGS`` does, then reports whether any JAX
# module (or flax/optax, which import it) was loaded.
_PROBE = """
import runpy, sys
sys.argv = ["laeo", *{args!r}]
try:
    runpy.run_module("laeo_algo.cli", run_name="__main__")
except SystemExit as e:
    code = e.code
else:
    code = 0
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "flax", "optax"))
print("EXIT", code, "HEAVY", heavy)
"""


def _probe(args: list[str]) -> str:
    done = subprocess.run(
        [sys.executable, "-c", _PROBE.format(args=args)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


@pytest.mark.parametrize(
    "args", [["--help"], ["train", "--help"], ["eval", "--help"], ["reproduce", "--help"]]
)
def test_help_does_not_import_jax(args) -> None:
    out = _probe(args)
    assert "usage: laeo" in out
    assert out.strip().endswith("EXIT 0 HEAVY []"), out[-400:]


def test_installed_laeo_help_answers() -> None:
    exe = Path(sys.executable).parent / "laeo"  # the console script next to this interpreter
    if not exe.exists():
        pytest.skip("the laeo console script is not installed next to this interpreter")
    done = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "usage: laeo" in done.stdout, done.stderr


def test_lazy_package_keeps_its_public_names() -> None:
    code = (
        "import sys, laeo_algo\n"
        "assert 'jax' not in sys.modules\n"
        "from laeo_algo import fit, evaluate, get_config, load_agent, CEMPolicy, AGENTS\n"
        "assert 'jax' in sys.modules\n"
        "import laeo_algo.evaluate\n"
        # the function, not the submodule of the same name
        "assert callable(laeo_algo.evaluate) and laeo_algo.evaluate is evaluate\n"
        "assert get_config('small', method='oril').reward_hidden == (256, 256)\n"
        "assert set(laeo_algo.__all__) <= set(dir(laeo_algo))\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr
