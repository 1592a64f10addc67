import pytest
import torch


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    """One intra-op thread for the whole suite: the tiny test models gain nothing from more, and on a shared
    2-core machine (CI) extra threads stall on oversubscription. Session scope, so that module fixtures such
    as the experiments' ``rosa experiment all --scale tiny`` run under it too."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
