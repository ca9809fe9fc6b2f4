"""The suite's one-thread setting (tests/conftest.py) reaches every pool the core uses."""

from __future__ import annotations

import numpy as np
import scipy.linalg
import torch
from threadpoolctl import threadpool_info


def test_every_blas_and_openmp_pool_has_one_thread() -> None:
    scipy.linalg.eigh(np.eye(2))  # scipy's own OpenBLAS is loaded by now
    pools = threadpool_info()
    assert any(p["user_api"] == "blas" for p in pools), pools
    threads = {p["filepath"]: p["num_threads"] for p in pools}
    assert set(threads.values()) == {1}, threads
    assert torch.get_num_threads() == 1
