"""Shared test settings: one torch thread (the tests' tensors are small; threads only contend)."""
from __future__ import annotations

import torch

torch.set_num_threads(1)
