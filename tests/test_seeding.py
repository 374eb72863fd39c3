"""Generators seeded many at a time draw what numpy's own, built one at a time, draw."""

from __future__ import annotations

import math

import numpy as np
import pytest

from forkctl.seeding import (
    BATCHED,
    generator_words,
    pcg64_states,
    pcg64_words,
    seeded_generators,
    standard_normals,
)
from forkctl.sim import batch as batch_module
from forkctl.types import Pose2D
from forkctl.world.situations import START_POSE, StartPerturbation

EDGES = [0, 1, 2, 255, 256, 65535, 65536, 2**31 - 1, 2**31, 2**32 - 2, 2**32 - 1]


def _numpy(seed: int, key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, key]))


@pytest.mark.parametrize("key", [0, 1, 0x5EED, 0xA11CE, 2**32 - 1])
def test_the_states_are_numpys_for_edge_and_random_seeds(key):
    seeds = EDGES + np.random.default_rng(key).integers(0, 2**32, 200).tolist()
    expected = [np.random.PCG64(np.random.SeedSequence([s, key])).state["state"] for s in seeds]
    assert pcg64_states(seeds, key) == [(e["state"], e["inc"]) for e in expected]


def test_seeded_generators_draw_numpys_streams_below_and_above_the_batch_size():
    for count in (1, BATCHED - 1, BATCHED, 3 * BATCHED):
        seeds = list(range(1000, 1000 + count))
        kept = [np.random.default_rng(99) for _ in seeds]
        for seed, generator in zip(seeds, seeded_generators(seeds, 0xA11CE, kept)):
            np.testing.assert_array_equal(
                generator.standard_normal((64, 4)), _numpy(seed, 0xA11CE).standard_normal((64, 4))
            )
    # One generator kept for every seed serves each in turn.
    shared = [np.random.default_rng(0)] * 40
    rows = standard_normals(range(40), 7, 5)
    np.testing.assert_array_equal(rows[39], _numpy(39, 7).standard_normal(5))
    assert len(list(seeded_generators(range(40), 7, shared))) == 40


def test_seeds_out_of_range_are_refused_or_left_to_numpy():
    with pytest.raises(ValueError, match=r"\[0, 2\*\*32\)"):
        pcg64_states([2**32], 1)
    with pytest.raises(ValueError, match=r"\[0, 2\*\*32\)"):
        pcg64_states([-1], 1)
    big = [2**40 + k for k in range(BATCHED)]  # numpy's own path takes them
    generators = list(seeded_generators(big, 3))
    np.testing.assert_array_equal(generators[-1].random(3), _numpy(big[-1], 3).random(3))


def test_start_poses_together_are_the_start_pose_of_each_seed():
    perturbation = StartPerturbation()

    def one_at_a_time(seed):  # the start pose as its formula gives it, seed by seed
        offsets = np.clip(_numpy(seed, 0x5EED).standard_normal(3), -3.0, 3.0)
        return Pose2D(
            START_POSE.x + 0.02 * float(offsets[0]),
            START_POSE.y + 0.02 * float(offsets[1]),
            START_POSE.yaw + math.radians(0.5) * float(offsets[2]),
        )

    seeds = list(range(0, 700, 7)) + EDGES
    together = perturbation.start_poses(seeds)
    for seed, row in zip(seeds, together):
        assert Pose2D(*row.tolist()) == one_at_a_time(seed) == perturbation.start_pose(seed)


def _words(seed: int, key: int) -> list[int]:
    state = np.random.PCG64(np.random.SeedSequence([seed, key])).state["state"]
    mask = (1 << 64) - 1
    return [state["state"] >> 64, state["state"] & mask, state["inc"] >> 64, state["inc"] & mask]


def test_the_words_are_numpys_states_for_any_seed_and_a_key_per_seed():
    seeds = EDGES + [2**32, 2**40 + 3, 10**30]  # the last three numpy's own path takes
    keys = [0x5EED if k % 2 else 0xA11CE for k in range(len(seeds))]
    expected = [_words(seed, key) for seed, key in zip(seeds, keys)]
    assert generator_words(seeds, keys).tolist() == expected
    assert pcg64_words(EDGES, keys[: len(EDGES)]).tolist() == expected[: len(EDGES)]
    with pytest.raises(ValueError, match=r"\[0, 2\*\*32\)"):
        pcg64_words([1], [2**32])


def test_the_compiled_seeding_is_numpys():
    if not batch_module.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    from forkctl.seeding import HASHING
    from forkctl.sim.draws import seed_words

    rng = np.random.default_rng(4)
    seeds = np.array(EDGES + rng.integers(0, 2**32, 500).tolist(), np.int64)
    keys = np.array([0, 2**32 - 1, *rng.integers(0, 2**32, len(seeds) - 2)], np.int64)
    expected = [_words(int(seed), int(key)) for seed, key in zip(seeds, keys)]
    assert seed_words(seeds, keys, HASHING).tolist() == expected


def test_the_compiled_generators_draw_numpys_standard_normals_to_the_bit():
    if not batch_module.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    from forkctl.sim.draws import standard_normals as compiled

    seeds = EDGES + np.random.default_rng(3).integers(0, 2**32, 289).tolist()
    # 1.2 million draws: thousands outside the ziggurat's boxes, hundreds in its tail.
    drawn = compiled(generator_words(seeds, 0xA11CE), 4000)
    expected = np.array([_numpy(seed, 0xA11CE).standard_normal(4000) for seed in seeds])
    np.testing.assert_array_equal(drawn.view(np.uint64), expected.view(np.uint64))
