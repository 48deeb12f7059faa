"""Hand arrays to numba kernels: the bound ones by reference, each call's input in the compiled layout.

A kernel that takes a NamedTuple of arrays unboxes every field on every call: for the task's
80-odd fields that cost 13 µs, more than the work at one world. :func:`hold` wraps the tuple in a
numba struct once, so each call passes one pointer. Its owner must therefore never rebind an array
it has handed over; it updates them in place. :func:`compiled_for` then takes a per-step kernel's
machine code once, so that its calls skip numba's type dispatch.

:func:`kernel_input` checks and, where needed, converts the one array a call brings (actions,
targets).
"""

from __future__ import annotations

import numpy as np
from numba import njit, typeof, types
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


def compiled_for(kernel, *args):
    """``kernel``'s compiled entry point for the types of ``args``: a callable that skips numba's
    dispatch. The dispatcher types every argument on every call; for a held struct that is a
    Python-level attribute read, 0.9 of a 1.7 µs call in a tight loop, and several times that
    after a physics step, with the interpreter's caches cold. A per-step kernel's argument types
    never change, so they are resolved once here. The entry point does not check them: each call
    must pass exactly these types (the same held struct, arrays through :func:`kernel_input`,
    options typed by ``TaskConfig``). Not picklable: its owner rebinds it with its held struct.
    """
    return kernel.compile(tuple(typeof(arg) for arg in args))


FLOAT64 = np.dtype(np.float64)
NUMBER_KINDS = "biuf"  # numpy dtype kinds of numbers: bool, signed and unsigned int, float


def kernel_input(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``value`` as the array the kernels are compiled for: float64 of ``shape``, C-contiguous,
    aligned and writeable; ``value`` itself, uncopied, when it already is one (a front-end's own
    buffer). Any other layout would make numba compile a new specialisation of the kernel, a
    stall of about 3 s (a strided view, such as a column slice of a larger array, or a read-only
    array), and a bound entry point (:func:`compiled_for`) would read it wrongly. An ndarray
    subclass comes back as a plain ndarray. Text is refused even where it reads as numbers.
    """
    if type(value) is np.ndarray and value.dtype is FLOAT64 and value.shape == shape and value.flags.carray:
        return value
    try:
        given = np.asarray(value)
        if given.dtype.kind not in NUMBER_KINDS:  # text, objects
            raise TypeError
        array = np.require(given, np.float64, ("C", "A", "W", "E"))
    except (TypeError, ValueError):  # text, objects, or a ragged sequence
        raise ValueError(f"{name}: not an array of numbers of shape {shape}: {value!r:.80}") from None
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    return array
