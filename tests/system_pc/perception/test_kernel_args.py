"""Kernel arguments: arrays as the eager signatures take them, records as numba types."""

from __future__ import annotations

import numpy as np
import pytest

from system_pc.perception.kernel_args import kernel_array, tuple_type


def test_an_array_that_fits_is_handed_over_as_it_is() -> None:
    a = np.zeros((3, 4))
    assert kernel_array(a) is a
    flags = np.zeros(4, dtype=bool)
    assert kernel_array(flags, bool) is flags


@pytest.mark.parametrize(
    "make",
    [
        lambda: np.zeros((4, 3)).T,  # not C-contiguous
        lambda: np.broadcast_to(np.zeros(3), (4, 3)),  # read-only
        lambda: np.zeros((3, 4), dtype=np.float32),  # another dtype
        lambda: [[0.0, 1.0]],  # not an array
    ],
)
def test_anything_else_becomes_a_contiguous_writeable_copy(make) -> None:  # type: ignore[no-untyped-def]
    src = make()
    out = kernel_array(src)
    assert out is not src and out.dtype == np.float64
    assert out.flags.c_contiguous and out.flags.writeable
    np.testing.assert_array_equal(out, np.asarray(src, dtype=np.float64))


def test_tuple_types_are_the_types_numba_gives_the_tuples() -> None:
    numba = pytest.importorskip("numba")
    f1 = numba.types.float64[::1]
    same = (np.zeros(2), np.zeros(3))
    mixed = (np.zeros(2), np.zeros(3, dtype=np.int64), 1.5)
    assert tuple_type(f1, f1) == numba.typeof(same)
    assert tuple_type(f1, numba.types.int64[::1], numba.types.float64) == numba.typeof(mixed)
