"""Channel representations, qHebb and SOLAR, exact to the paper's equations."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forkctl.learning import ChannelBasis, PredictiveCoding, QHebb, absolute_prior, outer_encode

BASIS = ChannelBasis(7, -1.0, 1.0)


def test_kernel_and_channel_placement_follow_eq_1():
    basis = ChannelBasis(7, 0.0, 1.0)
    assert basis.alpha == pytest.approx(5.0) and basis.beta == pytest.approx(1.5)
    # The range ends sit half a channel inside the outer channels (one lies outside each end).
    assert basis.to_xi(0.0) == pytest.approx(1.5) and basis.to_xi(1.0) == pytest.approx(6.5)
    coefficients = basis.encode(0.2)  # ξ = 2.5: channels 2 and 3 at distance 0.5, 1 and 4 at 1.5
    expected = [
        2 / 3 * math.cos(math.pi * (2.5 - k) / 3) ** 2 if abs(2.5 - k) < 1.5 else 0.0
        for k in range(1, 8)
    ]
    assert np.allclose(coefficients, expected, atol=1e-15)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1.0, 1.0))
def test_encode_decode_is_exact_over_the_whole_range(value):
    decoded, confidence = BASIS.decode(BASIS.encode(value))
    assert decoded == pytest.approx(value, abs=1e-12)
    assert confidence[0] == pytest.approx(0.5) and confidence[1] == pytest.approx(1.0)


@pytest.mark.parametrize("value", [-1.0, 1.0, -0.999999, 0.999999])
def test_encode_decode_is_exact_at_both_ends(value):
    assert BASIS.decode(BASIS.encode(value))[0] == pytest.approx(value, abs=1e-12)


def test_sparse_encoding_equals_the_dense_one():
    values = np.linspace(-1, 1, 501)
    indices, weights = BASIS.encode_sparse(values)
    dense = np.zeros((len(values), 7))
    np.put_along_axis(dense, indices, weights, axis=1)
    assert np.allclose(dense, BASIS.encode(values), atol=1e-15)


def test_bimodal_sample_keeps_two_modes_and_the_absolute_prior_selects_one():
    samples = np.concatenate([np.full(10, -0.6), np.full(11, 0.55)])
    density = BASIS.encode(samples).mean(axis=0)
    strongest, _ = BASIS.decode(density)
    assert strongest == pytest.approx(0.55)  # slightly more samples: the right mode wins
    masked = density.copy()
    masked[BASIS.encode(0.55) > 0] = 0.0
    assert BASIS.decode(masked)[0] == pytest.approx(-0.6)  # and the left mode is intact
    # The paper's turn priors, y_left|right(s) = ½(1 ± s), at the channel centres (IV).
    centres = BASIS.from_xi(np.arange(1, 8))
    for sign, expected in ((-1, -0.6), (+1, 0.55)):
        prior = 0.5 * (1 + sign * centres)
        chosen, _ = BASIS.decode(absolute_prior(density, prior, weight=0.8))
        assert chosen == pytest.approx(expected, abs=0.05)  # the favoured mode, slightly pulled


@pytest.mark.parametrize("delta", [0.03, -0.08, 0.1, 0.25, -0.4])
def test_relative_prior_shifts_the_value_exactly_with_the_full_decode(delta):
    y = BASIS.encode(0.1)
    shifted = BASIS.shift(y, delta)
    assert BASIS.decode_full(shifted) == pytest.approx(0.1 + delta, abs=1e-12)
    assert shifted.sum() == pytest.approx(y.sum())  # a rotation about w3: r2 is kept


def test_relative_prior_kernel_is_the_papers():
    delta_eta = 0.3  # channel units
    a = 2 * math.pi * delta_eta / 3
    h = [
        (math.sqrt(3) * math.sin(a) - math.cos(a) + 1) / 3,
        (2 * math.cos(a) + 1) / 3,
        (1 - math.sqrt(3) * math.sin(a) - math.cos(a)) / 3,
    ]
    y = BASIS.encode(0.0)
    expected = np.array(
        [
            h[0] * (y[k - 1] if k > 0 else 0) + h[1] * y[k] + h[2] * (y[k + 1] if k < 6 else 0)
            for k in range(7)
        ]
    )
    assert np.allclose(BASIS.shift(y, delta_eta / BASIS.alpha), expected, atol=1e-15)


def test_outer_encoding_is_the_kronecker_product():
    a, b = ChannelBasis(7, 0, 1).encode(0.3), ChannelBasis(8, -1, 1).encode(-0.2)
    assert np.allclose(outer_encode(a, b), np.kron(a, b))


def random_sparse(rng, n, density=0.5):
    return rng.random(n) * (rng.random(n) < density)


@pytest.mark.parametrize("q", [1.0, 2.0, 3.0, 2.5])
def test_qhebb_update_equals_eq_2_computed_directly(q):
    rng = np.random.default_rng(1)
    learner = QHebb(6, 9, gamma=0.2, q=q, dtype=np.float64)
    linkage = np.zeros((6, 9))
    for _ in range(60):
        x, y = random_sparse(rng, 9), random_sparse(rng, 6)
        learner.learn(x, y)
        linkage = (0.8 * linkage**q + 0.2 * np.outer(y, x) ** q) ** (1 / q)
    assert np.allclose(learner.linkage, linkage, rtol=1e-10, atol=1e-14)
    x = random_sparse(rng, 9)
    assert np.allclose(learner.predict(x), linkage @ x)


def test_q_equal_one_is_the_exponential_moving_average_of_d():
    rng = np.random.default_rng(2)
    learner = QHebb(4, 5, gamma=0.1, q=1.0, dtype=np.float64)
    average = np.zeros((4, 5))
    for _ in range(40):
        x, y = rng.random(5), rng.random(4)
        learner.learn(x, y)
        average += 0.1 * (np.outer(y, x) - average)
    assert np.allclose(learner.linkage, average, atol=1e-13)


def test_large_q_approaches_the_elementwise_maximum():
    rng = np.random.default_rng(3)
    learner = QHebb(4, 5, gamma=0.1, q=200.0, dtype=np.float64)
    outers = []
    for _ in range(15):
        x, y = rng.random(5), rng.random(4)
        learner.learn(x, y)
        outers.append(np.outer(y, x))
    assert np.allclose(learner.linkage, np.max(outers, axis=0), rtol=0.03)


def test_scale_renormalization_keeps_long_runs_finite_and_exact():
    rng = np.random.default_rng(4)
    learner = QHebb(5, 8, gamma=0.3, q=2.0, dtype=np.float32)
    linkage = np.zeros((5, 8))
    for _ in range(2000):
        x, y = random_sparse(rng, 8, 0.3), random_sparse(rng, 5, 0.3)
        learner.learn(x, y)
        linkage = np.sqrt(0.7 * linkage**2 + 0.3 * np.outer(y, x) ** 2)
    assert np.all(np.isfinite(learner.linkage))
    assert np.allclose(learner.linkage, linkage, rtol=1e-4, atol=1e-6)


def test_negative_feedback_weakens_exactly_the_connections_that_produced_the_mode():
    rng = np.random.default_rng(5)
    learner = QHebb(7, 10, gamma=0.5, q=1.0, dtype=np.float64)
    for _ in range(20):
        learner.learn(rng.random(10), rng.random(7))
    before = learner.linkage
    x = np.zeros(10)
    x[[2, 3]] = [0.5, 0.25]
    mode = BASIS.encode(0.2)  # the re-encoded prediction
    learner.inhibit(x, mode, strength=2.0)
    after = learner.linkage
    factor = 1 - 2.0 * np.outer(mode, x)
    assert np.allclose(after, before * np.clip(factor, 0, None))
    touched = np.outer(mode, x) > 0
    assert np.all(after[touched] < before[touched]) and np.array_equal(
        after[~touched], before[~touched]
    )
    with pytest.raises(ValueError, match="9/4"):
        learner.inhibit(x, mode, strength=3.0)


def test_positive_feedback_relearns_only_the_decoded_mode():
    learner = QHebb(7, 3, gamma=0.5, q=1.0, dtype=np.float64)
    x = np.array([1.0, 0.0, 0.0])
    learner.learn(x, BASIS.encode(-0.6) + BASIS.encode(0.5) * 1.1)  # two modes
    prediction = learner.predict(x)
    mode, _ = BASIS.decode(prediction)
    learner.learn(x, BASIS.encode(mode))  # reinforce the decoded mode only
    after = learner.predict(x)
    assert after[BASIS.encode(mode) > 0].sum() > prediction[BASIS.encode(mode) > 0].sum()
    assert after[BASIS.encode(-0.6) > 0][:1].sum() < prediction[BASIS.encode(-0.6) > 0][:1].sum()


def test_sparse_predictive_coding_matches_the_dense_moving_average():
    """Sparse frames give the offsets of the plain dense average, also across the rescale
    of the kept prediction (after about 620 frames at rate 0.2)."""
    rng = np.random.default_rng(3)
    size, rate, mean_rate = 500, 0.2, 0.05
    sparse, dense = PredictiveCoding(rate, mean_rate), PredictiveCoding(rate, mean_rate)
    prediction, mean = None, None
    for frame in range(900):
        indices = np.sort(rng.choice(size, 12 + frame % 5, replace=False))
        values = rng.random(len(indices)) + 0.1
        features = np.zeros(size)
        features[indices] = values
        if prediction is None:
            prediction, expected = features.copy(), 0.0
        else:  # the definition: cosine similarity against the average, minus its mean
            similarity = (
                prediction @ features / np.linalg.norm(prediction) / np.linalg.norm(features)
            )
            mean = similarity if mean is None else mean
            expected, mean = similarity - mean, mean + mean_rate * (similarity - mean)
            prediction += rate * (features - prediction)
        assert sparse.observe((indices, values), size=size) == pytest.approx(expected, abs=1e-9)
        assert dense.observe(features) == pytest.approx(expected, abs=1e-9)
    np.testing.assert_allclose(sparse.prediction, prediction, rtol=1e-9, atol=1e-12)


def test_predictive_coding_rewards_predictable_frames_and_punishes_surprises():
    coding = PredictiveCoding()
    rng = np.random.default_rng(6)
    base = rng.random(50)
    offsets = [coding.observe(base + 0.05 * rng.random(50)) for _ in range(30)]
    surprise = coding.observe(rng.random(50))
    calm = coding.observe(base + 0.01 * rng.random(50))
    assert surprise < 0 < calm and abs(np.mean(offsets[5:])) < 0.01


@pytest.mark.parametrize("basis", [ChannelBasis(32, 0.0, 1.0), ChannelBasis(7, -1.2, 1.2)])
def test_one_value_codes_bit_for_bit_as_an_array_of_them(basis):
    values = np.concatenate(
        [np.linspace(basis.low - 0.3, basis.high + 0.3, 2001), [basis.low, basis.high]]
    )
    indices, weights = basis.encode_sparse(values)  # numpy's path
    for k, value in enumerate(values):
        one_indices, one_weights = basis.encode_sparse(float(value))  # the scalar one
        assert one_indices.dtype == indices.dtype
        assert np.array_equal(one_indices, indices[k]) and np.array_equal(one_weights, weights[k])
    assert basis.encode_sparse(np.float64(0.5))[1].shape == (3,)


@pytest.mark.parametrize("basis", [ChannelBasis(7, -0.25, 1.0), ChannelBasis(8, -1.0, 1.0)])
def test_one_vector_decodes_bit_for_bit_as_a_batch_of_them(basis):
    rng = np.random.default_rng(14)
    vectors = rng.random((4000, basis.n_channels)) ** 3
    vectors[rng.random(vectors.shape) < 0.5] = 0.0
    vectors[::9] = 0.0
    vectors[1::9] = basis.encode(rng.uniform(basis.low - 0.1, basis.high + 0.1, len(vectors[1::9])))
    vectors[2::9] = np.round(vectors[2::9], 1)  # equal window sums
    values, confidence = basis.decode(vectors)  # numpy's path
    for k, vector in enumerate(vectors):
        one_value, one_confidence = basis.decode(vector)  # the floats' one
        assert one_value.shape == () and one_confidence.shape == (2,)
        assert np.array_equal(one_value, values[k], equal_nan=True)
        assert np.array_equal(one_confidence, confidence[k])
    assert np.isnan(values).sum() > 400  # the empty vectors
    infinite = np.zeros(basis.n_channels)
    infinite[2] = math.inf
    with np.errstate(invalid="ignore"):  # numpy's path, where it is not finite
        one, batch = basis.decode(infinite)[0], basis.decode(infinite[None])[0][0]
    assert np.array_equal(one, batch, equal_nan=True)
