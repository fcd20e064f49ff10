"""Shared pytest fixtures."""

from __future__ import annotations

import os

import torch

# One intra-op thread: tests that start node or DDP subprocesses would otherwise oversubscribe 2 cores.
torch.set_num_threads(int(os.environ.get("OBJDEPTH_TEST_THREADS", "1")))
