import warnings
from decimal import Decimal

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


# -- exact values of every function of envelope.py ---------------------------------------------
def _lines(env):
    return env.a.tolist(), env.b.tolist()


def test_constructor_converts_to_float_vectors_and_keeps_the_given_order():
    env = LowerLinearEnvelope([1, -2, 3], [0, 5, -1])
    assert env.a.dtype == np.float64 and env.b.dtype == np.float64
    assert _lines(env) == ([1.0, -2.0, 3.0], [0.0, 5.0, -1.0])
    assert env.n_lines == 3 and isinstance(env.n_lines, int)
    scalar = LowerLinearEnvelope(2.0, 1.0)  # a 0-d value is one line
    assert _lines(scalar) == ([2.0], [1.0]) and scalar.a.shape == (1,)


def test_both_arrays_are_read_only_and_the_callers_stay_writeable():
    a, b = np.array([1.0, -1.0]), np.array([0.0, 1.0])
    env = LowerLinearEnvelope(a, b)
    assert not env.a.flags.writeable and not env.b.flags.writeable
    assert a.flags.writeable and b.flags.writeable
    b[1] = 7.0
    assert env.b[1] == 1.0
    with pytest.raises(ValueError):
        env.b[0] = 3.0


def test_repr_eq_and_hash():
    env = LowerLinearEnvelope([1.0, -1.0], [0.0, 1.0])
    assert repr(env) == "LowerLinearEnvelope(a=[1.0, -1.0], b=[0.0, 1.0])"
    same = LowerLinearEnvelope([1, -1], [0, 1])
    assert env == same and hash(env) == hash(same)
    assert hash(env) == hash((env.a.tobytes(), env.b.tobytes()))
    assert env != LowerLinearEnvelope([1.0, -1.0], [0.0, 2.0])  # same slopes only
    assert env != LowerLinearEnvelope([1.0, -2.0], [0.0, 1.0])  # same intercepts only
    assert env.__eq__((env.a, env.b)) is NotImplemented
    assert env != "LowerLinearEnvelope"
    assert len({env, same, LowerLinearEnvelope([1.0], [0.0])}) == 2


def test_call_returns_a_float_for_scalars_and_the_shape_of_w():
    env = LowerLinearEnvelope([2.0, -1.0, 0.5], [0.0, 1.0, 0.2])
    assert env(0.1) == pytest.approx(0.2) and type(env(0.1)) is float
    assert type(env(np.float64(0.5))) is float and env(np.float64(0.5)) == 0.45
    W = np.array([[0.0, 0.1, 0.25, 0.8, 1.0], [0.5, 0.6, 0.7, 0.9, 0.05]])
    expected = np.minimum(np.minimum(2 * W, 1 - W), 0.5 * W + 0.2)
    values = env(W)
    assert values.shape == (2, 5)  # K = 3 lines: the minimum runs over the last axis
    np.testing.assert_allclose(values, expected, rtol=0, atol=1e-15)
    assert env([0.0, 1.0]).tolist() == [0.0, 0.0]


def test_single_line_is_its_own_reduction():
    env = LowerLinearEnvelope([-3.0], [2.0])
    red = env.reduced()
    assert _lines(red) == ([-3.0], [2.0])
    assert red.breakpoints.shape == (0,) and env.n_active == 1


def test_reduced_sorts_by_decreasing_slope_and_keeps_the_lowest_equal_slope():
    env = LowerLinearEnvelope([-1.0, 1.0, 1.0], [1.0, 0.3, 0.0])
    assert _lines(env.reduced()) == ([1.0, -1.0], [0.0, 1.0])
    # equal slopes at the start: the lower intercept stays, whichever comes first
    assert _lines(LowerLinearEnvelope([1.0, 1.0, -1.0], [0.0, 0.3, 1.0]).reduced()) == (
        [1.0, -1.0],
        [0.0, 1.0],
    )


def test_reduced_keeps_a_middle_line_active_on_an_interval():
    env = LowerLinearEnvelope([-1.0, 0.0, 1.0], [1.0, 0.4, 0.0])
    red = env.reduced()
    assert _lines(red) == ([1.0, 0.0, -1.0], [0.0, 0.4, 1.0])
    np.testing.assert_allclose(red.breakpoints, [0.4, 0.6], rtol=0, atol=1e-15)
    assert env.n_active == 3


def test_reduced_drops_a_middle_line_above_the_others():
    env = LowerLinearEnvelope([1.0, 0.0, -1.0], [0.0, 0.8, 1.0])  # meets the others above
    assert _lines(env.reduced()) == ([1.0, -1.0], [0.0, 1.0])


def test_reduced_drops_a_middle_line_through_the_crossing_point():
    # all three lines meet at W = 0.5: the middle one is never the unique minimum
    env = LowerLinearEnvelope([1.0, 0.0, -1.0], [0.0, 0.5, 1.0])
    assert _lines(env.reduced()) == ([1.0, -1.0], [0.0, 1.0])


def test_reduced_clips_to_the_unit_interval_exactly():
    # crossing exactly at W = 0: the steeper line is only the minimum at 0
    assert _lines(LowerLinearEnvelope([2.0, 1.0], [0.0, 0.0]).reduced()) == ([1.0], [0.0])
    # crossing exactly at W = 1: the second line is only the minimum at 1
    assert _lines(LowerLinearEnvelope([1.0, -1.0], [0.0, 2.0]).reduced()) == ([1.0], [0.0])
    # crossings just inside (0, 1) keep both lines
    assert LowerLinearEnvelope([2.0, 1.0], [0.0, 1e-9]).n_active == 2
    assert LowerLinearEnvelope([1.0, -1.0], [0.0, 2.0 - 1e-9]).n_active == 2


def test_reduced_drops_several_leading_and_trailing_lines():
    # crossings at W = −3, −2, −1: only the last line is active on (0, 1)
    leading = LowerLinearEnvelope([4.0, 3.0, 2.0, 1.0], [0.0, -3.0, -5.0, -6.0])
    assert _lines(leading.reduced()) == ([1.0], [-6.0])
    # crossings at W = 1, 2, 3: only the first line is active on (0, 1)
    trailing = LowerLinearEnvelope([1.0, 0.0, -1.0, -2.0], [0.0, 1.0, 3.0, 6.0])
    assert _lines(trailing.reduced()) == ([1.0], [0.0])
    # both at once, around one line active on the whole interval
    both = LowerLinearEnvelope(
        [5.0, 4.0, 3.0, 2.0, 1.0, 0.0, -1.0], [0.0, -3.0, -5.0, -6.0, -5.0, -3.0, 0.0]
    )  # crossings −3, −2, −1, 1, 2, 3
    assert _lines(both.reduced()) == ([2.0], [-6.0])
    assert both.n_active == 1 and both.breakpoints.shape == (0,)


def test_breakpoints_exact_values():
    env = LowerLinearEnvelope.tangents(2.0, 4)
    np.testing.assert_allclose(env.breakpoints, [0.25, 0.5, 0.75], rtol=0, atol=1e-15)
    env = LowerLinearEnvelope([3.0, 1.0, -2.0], [0.0, 0.2, 1.4])  # crossings 0.1 and 0.4
    np.testing.assert_allclose(env.breakpoints, [0.1, 0.4], rtol=0, atol=1e-15)


def test_theta_orders_equal_slopes_by_intercept():
    env = LowerLinearEnvelope([1.0, 1.0, 4.0], [2.0, 0.5, 0.0])
    # sorted: (4, 0), (1, 0.5), (1, 2)
    np.testing.assert_array_equal(env.theta, [4.0, -3.0, 0.0, 0.5, 1.5])
    assert env.theta.shape == (5,)
    np.testing.assert_array_equal(LowerLinearEnvelope([2.5], [7.0]).theta, [2.5])


def test_from_theta_exact_lines():
    env = LowerLinearEnvelope.from_theta([2.0, -1.0, -0.5, 0.25, 0.5])
    assert _lines(env) == ([2.0, 1.0, 0.5], [0.0, 0.25, 0.75])
    assert _lines(LowerLinearEnvelope.from_theta([2.5])) == ([2.5], [0.0])
    assert _lines(LowerLinearEnvelope.from_theta(np.array([1, -2, 3]))) == ([1.0, -1.0], [0.0, 3.0])


def test_latent_exact_values_and_strict_inequality():
    env = LowerLinearEnvelope([1.0, -1.0], [0.0, 1.0])  # Δa = −2, Δb = 1: z = 1 iff W > 0.5
    z = env.latent([0.2, 0.5, 0.7])
    assert z.dtype == np.int8 and z.tolist() == [[0], [0], [1]]
    # lines given in another order: z follows the decreasing-slope order of theta
    assert LowerLinearEnvelope([-1.0, 1.0], [1.0, 0.0]).latent([0.7]).tolist() == [[1]]
    assert env.latent(0.9).tolist() == [[1]]  # a scalar is one clique
    three = LowerLinearEnvelope([1.0, 0.0, -1.0], [0.0, 0.4, 1.0])
    assert three.latent([0.1, 0.5, 0.9]).tolist() == [[0, 0], [1, 0], [1, 1]]
    assert LowerLinearEnvelope([1.0], [0.0]).latent([0.3, 0.6]).shape == (2, 0)


def test_tangents_exact_lines():
    env = LowerLinearEnvelope.tangents(2.0, 2)  # tangents of 8W(1 − W) at W = 1/4, 3/4
    assert _lines(env) == ([4.0, -4.0], [0.5, 4.5])
    assert _lines(LowerLinearEnvelope.tangents(2.0, 1)) == ([0.0], [2.0])
    env = LowerLinearEnvelope.tangents(1.0, 4)
    np.testing.assert_allclose(env.a, [3.0, 1.0, -1.0, -3.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(env.b, [0.0625, 0.5625, 1.5625, 3.0625], rtol=0, atol=1e-15)


def test_tangents_bad_arguments():
    with pytest.raises(InputError, match=r"^height must be finite, got nan$"):
        LowerLinearEnvelope.tangents(float("nan"), 3)
    with pytest.raises(InputError, match=r"^height must be finite, got inf$"):
        LowerLinearEnvelope.tangents(float("inf"), 3)
    with pytest.raises(InputError, match=r"^n_lines must be at least 1, got 0$"):
        LowerLinearEnvelope.tangents(1.0, 0)


def test_crossing_and_lower_hull_helpers():
    from seqpgm.mrf.envelope import _crossing, _lower_hull

    a, b = np.array([2.0, 1.0, -1.0]), np.array([0.0, 0.5, 2.5])
    assert _crossing(a, b, 0) == 0.5 and _crossing(a, b, 1) == 1.0
    assert type(_crossing(a, b, 0)) is float
    assert _lower_hull(a, b) == [0, 1, 2]
    # line 1 meets line 0 above line 2 (crossing 0.8 > 0.5): dropped
    assert _lower_hull(np.array([1.0, 0.0, -1.0]), np.array([0.0, 0.8, 1.0])) == [0, 2]
    # a tie (all meet at one point) drops the middle line too
    assert _lower_hull(np.array([1.0, 0.0, -1.0]), np.array([0.0, 0.5, 1.0])) == [0, 2]
    # two lines dropped by one later line
    a4, b4 = np.array([3.0, 2.0, 1.0, -3.0]), np.array([0.0, 0.5, 0.9, 1.0])
    assert _lower_hull(a4, b4) == [0, 3]
    assert _lower_hull(np.array([1.0]), np.array([0.0])) == [0]


def test_as_envelope_list_repeats_a_shared_envelope():
    from seqpgm.mrf.envelope import as_envelope_list

    env = LowerLinearEnvelope([1.0], [0.0])
    shared = as_envelope_list(env, 3)
    assert len(shared) == 3 and all(e is env for e in shared)
    assert as_envelope_list(env, 0) == []
    other = LowerLinearEnvelope([2.0], [0.0])
    per = as_envelope_list((e for e in (env, other)), 2)  # any iterable
    assert per == [env, other] and isinstance(per, list)


@pytest.mark.parametrize(
    ("envelope", "message"),
    [
        (None, "got NoneType"),
        ("ab", "got str"),
        (b"ab", "got bytes"),
        (3.0, "got float"),
    ],
)
def test_as_envelope_list_rejects_other_types(envelope, message):
    from seqpgm.mrf.envelope import as_envelope_list

    full = "envelope must be a LowerLinearEnvelope or a sequence with one per clique, " + message
    with pytest.raises(InputError, match=f"^{full}$"):
        as_envelope_list(envelope, 2)


def test_as_envelope_list_checks_length_and_items():
    from seqpgm.mrf.envelope import as_envelope_list

    env = LowerLinearEnvelope([1.0], [0.0])
    with pytest.raises(
        InputError,
        match=r"^envelope sequence must hold one LowerLinearEnvelope per clique: the MRF has "
        r"2 cliques, the sequence 3 envelopes$",
    ):
        as_envelope_list([env, env, env], 2)
    with pytest.raises(InputError, match=r"^envelope\[1\] must be a LowerLinearEnvelope, got int$"):
        as_envelope_list([env, 5], 2)


def test_stack_lines_pads_with_a_line_that_is_never_the_minimum():
    from seqpgm.mrf.envelope import stack_lines

    slopes, intercepts = stack_lines(
        [LowerLinearEnvelope([1.0, 2.0], [3.0, 4.0]), LowerLinearEnvelope([5.0], [6.0])]
    )
    assert slopes.tolist() == [[1.0, 2.0], [5.0, 0.0]]
    assert intercepts.tolist() == [[3.0, 4.0], [6.0, np.inf]]
    single, _ = stack_lines([LowerLinearEnvelope([1.0], [0.0])])
    assert single.shape == (1, 1)


@pytest.mark.parametrize(
    ("a", "b", "message"),
    [
        (
            [1.0, 2.0],
            [0.0],
            r"^a and b must have the same length \(one slope and one intercept per line\), "
            r"got 2 slopes and 1 intercepts$",
        ),
        ([], [], r"^a must hold at least one value$"),
        ([1.0], [], r"^b must hold at least one value$"),
        ([[1.0], [2.0]], [0.0, 1.0], r"^a must be one-dimensional, got shape \(2, 1\)$"),
        ([0.0, 1.0], [[1.0, 2.0]], r"^b must be one-dimensional, got shape \(1, 2\)$"),
        ([1.0, np.nan, np.inf], [0.0, 1.0, 2.0], r"^a must be finite; a\[1\] = nan$"),
        ([1.0, 2.0], [0.0, -np.inf], r"^b must be finite; b\[1\] = -inf$"),
        (["x"], [0.0], r"^a must be an array of real numbers: "),
        ([1.0], [object()], r"^b must be an array of real numbers: "),
    ],
)
def test_bad_lines_raise_exact_messages(a, b, message):
    with pytest.raises(InputError, match=message):
        LowerLinearEnvelope(a, b)


def test_bad_theta_exact_messages():
    with pytest.raises(
        InputError, match=r"^theta must have odd length 2K − 1 \(K lines\), got length 4$"
    ):
        LowerLinearEnvelope.from_theta([1.0, 2.0, 3.0, 4.0])
    with pytest.raises(InputError, match=r"^theta must be finite; theta\[2\] = inf$"):
        LowerLinearEnvelope.from_theta([1.0, 0.0, np.inf])


def test_call_and_latent_convert_any_real_numbers_to_float():
    env = LowerLinearEnvelope([1.0, -1.0], [0.0, 1.0])
    decimals = [Decimal("0.25"), Decimal("0.75")]
    values = env(decimals)
    assert values.dtype == np.float64 and values.tolist() == [0.25, 0.25]
    assert env(Decimal("0.5")) == 0.5
    assert env.latent(decimals).tolist() == [[0], [1]]
    assert env(np.array([0, 1])).tolist() == [0.0, 0.0]  # integer W


def test_reduction_of_repeated_slopes_needs_no_division_by_zero():
    # a repeated slope after the first: only the lower intercept reaches the hull
    env = LowerLinearEnvelope([3.0, 1.0, 1.0, -2.0], [0.0, 0.2, 0.5, 1.4])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a zero-slope-difference crossing would warn
        red = env.reduced()
    assert _lines(red) == ([3.0, 1.0, -2.0], [0.0, 0.2, 1.4])
