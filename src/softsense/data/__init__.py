"""Datasets: generation (resumable, process pool), Zarr storage, verification.

Today: the grasp (tactile) datasets ``grasp-shape`` and ``grasp-stiffness``. The motion
datasets (trajectory optimisation), PyTorch datasets and Ray scale-out are in progress.
"""

from .generate import KINDS, generate
from .store import DatasetError, DatasetStore, open_dataset
from .verify import verify

__all__ = ["KINDS", "DatasetError", "DatasetStore", "generate", "open_dataset", "verify"]
