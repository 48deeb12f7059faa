"""Fixtures shared by the motion/retargeting tests (imported by those modules, not a conftest)."""

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Run torch on one thread, as the CLI does: on shared, busy cores torch's spinning worker
    threads make the IK's many small ops tens of times slower. Restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
