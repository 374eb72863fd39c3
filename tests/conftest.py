"""Shared fixtures: the default truck, pallet and a noise-free simulator without images."""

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
