"""Shared fixtures: the default truck, pallet, a noise-free simulator without images, torch on
one thread."""

import pytest

from forkctl import EuroPallet, ForkliftParams, KinematicSim


@pytest.fixture
def params() -> ForkliftParams:
    return ForkliftParams()


@pytest.fixture
def pallet() -> EuroPallet:
    return EuroPallet()


@pytest.fixture
def blind_sim() -> KinematicSim:
    return KinematicSim(noise=False, render=False)


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test (the policies set it for the whole process, so a
    training's round-off would otherwise depend on which tests ran before), restored after."""
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
