import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seqpgm.errors import InputError, SeqpgmError
from seqpgm.mrf import LowerLinearEnvelope

from .strategies import envelopes

GRID = np.linspace(0.0, 1.0, 1001)


def test_evaluates_minimum_of_lines():
    env = LowerLinearEnvelope([2.0, -1.0, 0.5], [0.0, 1.0, 0.2])
    W = np.array([0.0, 0.1, 0.5, 0.9, 1.0])
    expected = np.min(np.stack([2 * W, 1 - W, 0.5 * W + 0.2]), axis=0)
    np.testing.assert_allclose(env(W), expected)
    assert isinstance(env(0.3), float)
    assert env(np.zeros((2, 3))).shape == (2, 3)


def test_arrays_are_read_only_copies():
    a = np.array([1.0, -1.0])
    env = LowerLinearEnvelope(a, [0.0, 1.0])
    a[0] = 5.0
    assert env.a[0] == 1.0
    with pytest.raises(ValueError):
        env.a[0] = 3.0


@given(envelopes())
@settings(max_examples=300)
def test_reduced_keeps_values_on_unit_interval(env):
    red = env.reduced()
    np.testing.assert_allclose(red(GRID), env(GRID), rtol=1e-12, atol=1e-12)


@given(envelopes())
@settings(max_examples=300)
def test_reduced_lines_are_all_active(env):
    red = env.reduced()
    assert np.all(np.diff(red.a) < 0), "slopes strictly decreasing"
    bp = red.breakpoints
    assert bp.shape == (red.n_lines - 1,)
    # eq. 4.18: 0 < breakpoints strictly increasing < 1
    assert np.all(bp > 0) and np.all(bp < 1) and np.all(np.diff(bp) > 0)
    # every kept line is the unique minimum in the middle of its interval
    edges = np.concatenate([[0.0], bp, [1.0]])
    for k, mid in enumerate((edges[:-1] + edges[1:]) / 2):
        values = red.a * mid + red.b
        assert np.argmin(values) == k
        assert np.sum(values == values.min()) == 1
    assert red.reduced() == red


def test_reduction_drops_known_redundant_lines():
    # line 2 never below the others; line 3 active only for W > 1; line 4 duplicates line 1's slope
    env = LowerLinearEnvelope([1.0, 0.0, -1.0, -5.0, 1.0], [0.0, 0.9, 1.0, 6.5, 0.3])
    red = env.reduced()
    np.testing.assert_array_equal(red.a, [1.0, -1.0])
    np.testing.assert_array_equal(red.b, [0.0, 1.0])
    np.testing.assert_allclose(red.breakpoints, [0.5])
    assert env.n_active == 2


def test_tangent_envelope_has_all_lines_active():
    env = LowerLinearEnvelope.tangents(10.0, 10)
    assert env.n_lines == env.n_active == 10
    assert env(0.0) == pytest.approx(10.0 / 100)
    assert env(1.0) == pytest.approx(10.0 / 100)
    np.testing.assert_allclose(env.breakpoints, np.arange(1, 10) / 10)


@given(envelopes())
@settings(max_examples=200)
def test_theta_round_trip_is_the_same_potential_shifted(env):
    theta = env.theta
    assert theta.shape == (2 * env.n_lines - 1,)
    back = LowerLinearEnvelope.from_theta(theta)
    shift = env(GRID) - back(GRID)
    np.testing.assert_allclose(shift, shift[0], atol=1e-9)
    np.testing.assert_allclose(back.theta, theta, atol=1e-12)
    assert back.b[0] == 0.0  # eq. 4.19


def test_theta_matches_eq_4_24():
    env = LowerLinearEnvelope([-1.0, 3.0, 1.0], [2.0, 0.5, 1.0])  # unsorted on purpose
    # sorted by decreasing slope: a = (3, 1, -1), b = (0.5, 1, 2)
    np.testing.assert_allclose(env.theta, [3.0, -2.0, -2.0, 0.5, 1.0])
    back = LowerLinearEnvelope.from_theta([3.0, -2.0, -2.0, 0.5, 1.0])
    np.testing.assert_allclose(back.a, [3.0, 1.0, -1.0])
    np.testing.assert_allclose(back.b, [0.0, 0.5, 1.5])


@given(envelopes(), st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20))
@settings(max_examples=200)
def test_latent_completion_reproduces_the_potential(env, values):
    """θ·ψ^H(W, z*) with z* of eq. 4.28 equals ψ(W) − b_1 for a concave (reduced) envelope."""
    red = env.reduced()
    W = np.asarray(values)
    z = red.latent(W)
    assert z.shape == (W.size, red.n_lines - 1)
    theta = red.theta
    k = red.n_lines
    features = np.concatenate([W[:, None], W[:, None] * z, z], axis=1)  # eq. 4.25
    np.testing.assert_allclose(features @ theta, red(W) - red.b[0], atol=1e-9)
    # z is monotone, as eq. 4.20 guarantees for the minimiser
    assert np.all(np.diff(z, axis=1) <= 0)
    assert features.shape[1] == 2 * k - 1


@pytest.mark.parametrize(
    ("a", "b", "message"),
    [
        ([1.0, 2.0], [0.0], "same length"),
        ([], [], "at least one"),
        ([[1.0], [2.0]], [[0.0], [1.0]], "one-dimensional"),
        ([1.0, np.nan], [0.0, 1.0], "finite"),
        ([1.0, 2.0], [0.0, np.inf], "finite"),
        (["x"], [0.0], "real numbers"),
    ],
)
def test_bad_lines_raise(a, b, message):
    with pytest.raises(InputError, match=message):
        LowerLinearEnvelope(a, b)


def test_bad_theta_raises():
    with pytest.raises(SeqpgmError, match="odd length"):
        LowerLinearEnvelope.from_theta([1.0, 2.0])
    with pytest.raises(SeqpgmError, match="finite"):
        LowerLinearEnvelope.from_theta([1.0, np.nan, 0.0])
