"""Fixtures shared by the market tests."""

import pytest
import torch

from seqpgm.market.synthetic import write_synthetic
from tests.market import tiny_bars


@pytest.fixture(autouse=True)
def _one_thread():
    """torch on one thread: on a busy 2-core machine two threads train 10-100x slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def bars_frame():
    """One sector of three stocks, three days of minute bars."""
    return tiny_bars(n_sectors=1, stocks_per_sector=3, days=3)


@pytest.fixture(scope="module")
def market(tmp_path_factory):
    """A written synthetic market (bars.parquet, sectors.csv): two sectors of three, 5 days."""
    folder = tmp_path_factory.mktemp("market")
    write_synthetic(folder, n_sectors=2, stocks_per_sector=3, days=5, seed=1)
    return folder
