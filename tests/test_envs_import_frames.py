"""The first ``gym.make`` and render of a LAEO env keep no frame of their caller alive.

gymnasium-robotics, metaworld's dependencies and PyOpenGL store an ``ImportError`` (with its
traceback) as a module global; before ``release_import_tracebacks`` that traceback pinned every
frame on the stack at the first import, locals included, so ``laeo_algo.fit``'s first run in a
process kept its whole training set in memory for good (two image runs in one worker: out of
memory). Each check runs in a fresh interpreter, where the imports really are first.
"""

from __future__ import annotations

import os
import subprocess
import sys
import types

import pytest

from laeo_data.envs.base import release_import_tracebacks

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


FIRST_MAKE = """
import gc, sys, weakref
import gymnasium as gym
import laeo_data

class Big:  # stands for a training set held by the caller
    pass

def caller():
    big = Big()
    env = gym.make(sys.argv[1])
    env.reset(seed=0)
    env.close()
    return weakref.ref(big)

ref = caller()
gc.collect()
assert ref() is None, "the caller's locals are still alive after it returned"
print("freed")
"""


@pytest.mark.parametrize(
    "env_id", ["LAEO/FetchReach-v0", "LAEO/FetchReachImage-v0", "LAEO/SawyerDrawerClose-v0"]
)
def test_first_make_and_render_free_the_callers_locals(env_id: str) -> None:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(
        [sys.executable, "-c", FIRST_MAKE, env_id],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert done.returncode == 0 and "freed" in done.stdout, done.stderr[-2000:]


def _raise_and_keep() -> BaseException:
    try:
        try:
            raise KeyError("inner")
        except KeyError as inner:
            raise ImportError("no such accelerator") from inner
    except ImportError as err:
        return err


def test_release_drops_tracebacks_of_stored_errors_and_their_causes() -> None:
    module = types.ModuleType("_laeo_test_optional_dependency")
    module.IMPORT_ERROR = _raise_and_keep()
    assert module.IMPORT_ERROR.__traceback__ is not None
    sys.modules[module.__name__] = module
    try:
        release_import_tracebacks()
    finally:
        del sys.modules[module.__name__]
    assert module.IMPORT_ERROR.__traceback__ is None
    assert module.IMPORT_ERROR.__cause__.__traceback__ is None
    assert str(module.IMPORT_ERROR) == "no such accelerator"  # the message stays
