"""``jaeger_marl.held``: kernels bound to their argument types, and the inputs they are given."""

import numpy as np
import pytest
from numba import njit, typeof

from jaeger_marl.held import compiled_for, kernel_input


@njit
def _weighted_row_sums(values, weight):
    out = np.empty(values.shape[0])
    for i in range(values.shape[0]):
        out[i] = weight * values[i].sum()
    return out


def test_compiled_for_is_the_dispatchers_code_for_those_types():
    values = np.arange(6.0).reshape(2, 3)
    bound = compiled_for(_weighted_row_sums, values, 2.0)
    np.testing.assert_array_equal(bound(values, 2.0), [6.0, 24.0])
    np.testing.assert_array_equal(bound(values + 1.0, 0.5), _weighted_row_sums(values + 1.0, 0.5))
    # One specialisation, made by compiled_for; the dispatcher's own call reused it.
    assert _weighted_row_sums.signatures == [(typeof(values), typeof(2.0))]
    assert compiled_for(_weighted_row_sums, values, 3.0) is bound


class _Tagged(np.ndarray):
    """An ndarray subclass, as some libraries hand out."""


@pytest.mark.parametrize("given", [
    np.repeat(np.ones((2, 3)), 2, axis=1)[:, ::2],  # strided
    np.ones((2, 3), dtype=np.float32),
    np.broadcast_to(np.ones(3), (2, 3)),  # read-only
    [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]],
    np.ones((2, 3)).view(_Tagged),
    np.ones((2, 3), dtype=">f8"),  # float64, but not in the machine's byte order
], ids=["strided", "float32", "read-only", "list", "subclass", "big-endian"])
def test_kernel_input_gives_the_one_compiled_layout(given):
    """What a bound kernel's entry point relies on: every accepted input arrives as float64,
    C-contiguous, aligned and writeable, and a conforming array is passed through uncopied."""
    converted = kernel_input(given, (2, 3), "targets")
    assert type(converted) is np.ndarray and typeof(converted) == typeof(np.zeros((2, 3)))
    assert converted.dtype.isnative
    np.testing.assert_array_equal(converted, np.ones((2, 3)))
    own = np.zeros((2, 3))
    assert kernel_input(own, (2, 3), "targets") is own


def test_kernel_input_names_a_wrong_shape():
    with pytest.raises(ValueError, match=r"targets: expected shape \(2, 3\), got \(3,\)"):
        kernel_input(np.zeros(3), (2, 3), "targets")
