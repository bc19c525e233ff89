"""`jaxgrasp.validation.check_range`, the one range rule of every config: each interval kind against
values inside, on and outside its bounds, NaN, inf, bools and arrays."""

import math

import numpy as np
import pytest

from jaxgrasp.validation import check_range


@pytest.mark.parametrize("value, low, high, kw", [
    (0.0, 0.0, 1.0, {}), (1.0, 0.0, 1.0, {}), (0.5, 0.0, 1.0, dict(low_open=True, high_open=True)),
    (3, 1, None, dict(integer=True)), (np.int64(7), None, 7, dict(integer=True)),
    (math.inf, 0.0, None, dict(allow_inf=True)), (np.array([0.1, 0.9]), 0.0, 1.0, {}),
    (-2.5, None, None, {}),
])
def test_values_in_range_pass(value, low, high, kw):
    check_range("x", value, low, high, **kw)


@pytest.mark.parametrize("value, low, high, kw, message", [
    (0.0, 0.0, 1.0, dict(low_open=True), "x: expected a number in (0, 1], got 0"),
    (1.0, 0.0, 1.0, dict(high_open=True), "x: expected a number in [0, 1), got 1"),
    (-1e-9, 0.0, None, {}, "x: expected a number >= 0, got -1e-09"),
    (math.nan, 0.0, 1.0, {}, "x: expected a number in [0, 1], got nan"),
    (math.inf, 0.0, None, {}, "x: expected a number >= 0, got inf"),
    (True, 1, None, dict(integer=True), "x: expected an integer >= 1, got True"),
    (2.0, 1, None, dict(integer=True), "x: expected an integer >= 1, got 2.0"),
    (0, 1, None, dict(integer=True), "x: expected an integer >= 1, got 0"),
    (np.array([0.5, 1.5, 2.0]), 0.0, 1.0, {}, "x: expected a number in [0, 1], got 1.5"),
    ("a", 0.0, 1.0, {}, "x: expected a number in [0, 1], got 'a'"),
    (True, 0.0, 1.0, {}, "x: expected a number in [0, 1], got True"),
    (2 ** 21, 1, 2 ** 20, dict(integer=True),
     "x: expected an integer in [1, 1048576], got 2097152"),
    # An int beyond float64 (`--set model.num_points=1000...0`), its digits cut in the message.
    (10 ** 400, 1, 2 ** 20, dict(integer=True),
     "x: expected an integer in [1, 1048576], got " + "1" + "0" * 79),
])
def test_values_out_of_range_are_named(value, low, high, kw, message):
    with pytest.raises(ValueError) as err:
        check_range("x", value, low, high, **kw)
    assert str(err.value) == message
