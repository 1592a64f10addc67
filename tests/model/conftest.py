import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The test machine is shared: one intra-op thread avoids oversubscription stalls (tiny models gain nothing)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
