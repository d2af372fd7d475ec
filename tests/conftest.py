"""Shared test settings: the torch thread count.

One thread by default (the tests' tensors are small; threads only contend). ``KDHP_TEST_THREADS=2 python -m
pytest`` runs the suite with two: every test must pass at any thread count, since a thread count changes how
BLAS splits its reductions, hence the last bits of a result.
"""
from __future__ import annotations

import os

import torch

_THREADS = os.environ.get("KDHP_TEST_THREADS", "1")
if not _THREADS.isdigit() or int(_THREADS) < 1:
    raise ValueError(f"KDHP_TEST_THREADS must be a positive integer, got {_THREADS!r}")
torch.set_num_threads(int(_THREADS))
