import pytest
import torch


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Files that hold a ``slow`` test run first, each file's tests in their own order.

    Why: ``make test`` hands whole files to two xdist workers (``--dist loadfile --no-loadscope-reorder``, so in
    this order). Handed out last, a file of minutes keeps one worker busy while the other has nothing left."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)  # stable: the rest keep the collection order


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    """One intra-op thread for the whole suite: the tiny test models gain nothing from more, and on a shared
    2-core machine (CI) extra threads stall on oversubscription. Session scope, so that module fixtures such
    as the experiments' ``rosa experiment all --scale tiny`` run under it too."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
