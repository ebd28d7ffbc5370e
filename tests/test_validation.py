"""The shared input checks (bpromp_jax.validation) and that every entry point uses them."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bpromp_jax import BayesianProMP, validation
from bpromp_jax.experiment import heldout_contexts
from bpromp_jax.strategies import make_strategy

finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(st.lists(st.tuples(finite, finite), min_size=1, max_size=4))
def test_a_box_is_accepted_exactly_when_every_low_is_below_its_high(pairs):
    b = np.array(pairs, dtype=float)
    if np.all(b[:, 0] < b[:, 1]):
        np.testing.assert_array_equal(validation.check_box(b, len(b)), b)
    else:
        with pytest.raises(ValueError, match="lower < upper"):
            validation.check_box(b, len(b))


@pytest.mark.parametrize(
    "bounds, n, flat, match",
    [
        ([[0.0, np.nan]], 1, False, "must be finite"),
        ([[0.0, np.inf]], 1, False, "must be finite"),
        ([[0.0, 1.0]], 2, False, r"shape \(2, 2\)"),
        ([0.0, 1.0, 0.0, 1.0], 2, False, r"shape \(2, 2\)"),
        ("abc", 1, False, "must be numbers"),
    ],
)
def test_a_bad_box_is_named(bounds, n, flat, match):
    with pytest.raises(ValueError, match=match):
        validation.check_box(bounds, n, flat=flat)


def test_flat_and_single_pair_boxes():
    np.testing.assert_array_equal(
        validation.check_box([0, 1, 2, 3], 2, flat=True), [[0.0, 1.0], [2.0, 3.0]]
    )
    np.testing.assert_array_equal(validation.check_box([0, 1], 1), [[0.0, 1.0]])


@pytest.mark.parametrize("value", [True, 1.0, "3", 0, -2])
def test_an_integer_check_refuses_bools_floats_strings_and_small_values(value):
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        validation.check_int("n", value, 1)


def test_integer_positive_and_seed_checks_accept_their_range():
    assert validation.check_int("n", np.int64(3), 1) == 3
    assert validation.check_int("n", None, 1, allow_none=True) is None
    assert validation.check_positive("s", 0.5) == 0.5
    for bad in (0.0, -1.0, np.nan, np.inf, "x"):
        with pytest.raises(ValueError, match="s must be a positive number"):
            validation.check_positive("s", bad)
    assert validation.check_seed(2**32 - 1) == 2**32 - 1
    with pytest.raises(ValueError, match=r"^seed must be at most 2"):
        validation.check_seed(2**32)
    with pytest.raises(ValueError, match=r"^test_seed must be an integer >= 0"):
        validation.check_seed(-1, "test_seed")


def test_entry_points_word_a_reversed_box_the_same_way():
    """The estimator, the strategies and the experiment helpers share one rule and message."""
    reversed_box = np.array([[1.0, 0.0]])
    with pytest.raises(ValueError, match="context_bounds needs lower < upper"):
        BayesianProMP(context_bounds=reversed_box)._bounds(1)
    strategy = make_strategy("random", n_context=1)
    with pytest.raises(ValueError, match="bounds needs lower < upper"):
        strategy.select_in_box(None, None, reversed_box)
    with pytest.raises(ValueError, match="bounds needs lower < upper"):
        heldout_contexts(reversed_box, 3)
