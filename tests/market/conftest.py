"""Fixtures shared by the market tests."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    """torch on one thread: on a busy 2-core machine two threads train 10-100x slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
