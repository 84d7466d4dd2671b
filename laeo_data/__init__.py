"""laeo_data: LAEO environments, the HDF5 dataset format and named, reproducible datasets."""

from laeo_data._gl import choose_gl_backend

choose_gl_backend()  # before anything imports mujoco

from laeo_data.catalog import load, verify  # noqa: E402
from laeo_data.dataset import Dataset, DatasetError, Split, SuccessExamples  # noqa: E402
from laeo_data.envs import ENV_IDS, register_envs, scripted_expert  # noqa: E402
from laeo_data.format import write_dataset  # noqa: E402
from laeo_data.reference_scores import (  # noqa: E402
    ReferenceScores,
    normalized_score,
    reference_scores,
)
from laeo_data.versions import __version__  # noqa: E402

register_envs()


__all__ = [
    "ENV_IDS",
    "Dataset",
    "DatasetError",
    "ReferenceScores",
    "Split",
    "SuccessExamples",
    "__version__",
    "load",
    "normalized_score",
    "reference_scores",
    "register_envs",
    "scripted_expert",
    "verify",
    "write_dataset",
]
