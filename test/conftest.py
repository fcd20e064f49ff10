"""Shared pytest fixtures."""

from __future__ import annotations

import os

import torch

# Two cores: keep intra-op threads fixed so timings and results do not depend on the machine's load.
torch.set_num_threads(int(os.environ.get("OBJDEPTH_TEST_THREADS", "2")))
