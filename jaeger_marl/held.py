"""Hand a NamedTuple of arrays to numba kernels by reference.

A kernel that takes the tuple itself unboxes every field on every call: for the task's 80-odd
fields that cost 13 µs, more than the work at one world. :func:`hold` wraps the tuple in a numba
struct once, so each call passes one pointer. Its owner must therefore never rebind an array it
has handed over; it updates them in place.
"""

from __future__ import annotations

from numba import njit, types
from numba.experimental import structref
from numba.extending import overload


@structref.register
class _HolderType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class Held(structref.StructRefProxy):
    """A NamedTuple of arrays held by reference (what the kernels take); ``.arrays`` inside."""


structref.define_boxing(_HolderType, Held)


def _new_holder(arrays):  # typed by the overload below, so the constructor compiles to cache
    raise NotImplementedError


@overload(_new_holder)
def _new_holder_impl(arrays):
    holder_type = _HolderType([("arrays", arrays)])

    def impl(arrays):
        holder = structref.new(holder_type)
        holder.arrays = arrays
        return holder
    return impl


@njit(cache=True)
def hold(arrays):
    """A :class:`Held` of ``arrays`` (a NamedTuple of numpy arrays and scalars)."""
    return _new_holder(arrays)
