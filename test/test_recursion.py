"""core.recursion.first_order against the plain sequential loop it replaces."""
import numpy as np
import pytest

from eha_fdd.core.recursion import first_order


def loop(a, x, y0):
    y, prev = [], y0
    for v in x:
        prev = a * prev + v
        y.append(prev)
    return np.array(y)


@pytest.mark.parametrize("a, y0", [(0.5, 0.0), (-0.93, 2.5), (0.9995, -40.0), (0.999 * np.exp(0.3j), 1 - 2j),
                                   (0.2 - 0.7j, 0.0), (0.0, 7.0), (1e-9, 3.0)])
@pytest.mark.parametrize("n", [1, 2, 3, 17, 1000, 5000])
def test_matches_the_loop(a, y0, n):
    rng = np.random.default_rng(n)
    x = rng.normal(size=n) * 1e4 + 3e4
    if isinstance(a, complex):
        x = x + 1j * rng.normal(size=n)
    want = loop(a, x, y0)
    got = first_order(a, x, y0)
    assert got.dtype == want.dtype and got.shape == (n,)
    # rounding only: relative to the output's scale
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_a_zero_is_the_input():
    x = np.array([1.0, -2.0, 3.5])
    np.testing.assert_array_equal(first_order(0.0, x, 9.0), x)


def test_empty_input():
    y = first_order(0.5 + 0.1j, np.zeros(0), 3.0)
    assert y.shape == (0,) and y.dtype == complex


def test_initial_state_alone_decays():
    y = first_order(0.8, np.zeros(6), 1.0)
    np.testing.assert_allclose(y, 0.8 ** np.arange(1, 7), rtol=1e-15)


def test_input_left_alone():
    x = np.arange(5.0)
    first_order(0.5, x, 1.0)
    np.testing.assert_array_equal(x, np.arange(5.0))
