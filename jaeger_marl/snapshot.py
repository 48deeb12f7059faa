"""Exact snapshots of simulator/task objects, so a resumed run continues bit for bit.

An object's snapshot is every numpy array it owns (views are skipped: they follow their base),
its named integer scalars (ring positions, each checked against the exclusive bound the caller
gives), and its random generator's state. Arrays an object no longer owns are named as
``retired`` on restore, so checkpoints written by earlier versions still load. A snapshot that
lacks a field is refused, except the ``derived`` ones the caller recomputes: a partial restore
would go on from a state that never existed.
"""

from __future__ import annotations

import numbers
from typing import Any, Iterable, Mapping

import numpy as np

from .held import NUMBER_KINDS


def _owned_arrays(obj: Any) -> dict[str, np.ndarray]:
    return {k: v for k, v in vars(obj).items() if isinstance(v, np.ndarray) and v.base is None}


def take(obj: Any, scalars: Iterable[str] = ()) -> dict[str, Any]:
    state = {k: v.copy() for k, v in _owned_arrays(obj).items()}
    state.update({k: getattr(obj, k) for k in scalars})
    state["rng"] = obj.rng.bit_generator.state
    return state


def check(obj: Any, state: dict[str, Any], scalars: Mapping[str, int] = {}, retired: Iterable[str] = (),
          derived: Iterable[str] = ()) -> None:
    """A ValueError if ``state`` cannot be restored into ``obj``; nothing is changed, so a caller
    restoring several objects checks them all first and a refused snapshot leaves none half-loaded.
    ``scalars``: name -> exclusive upper bound of that integer."""
    retired = set(retired)
    kind = type(obj).__name__
    missing = sorted({*_owned_arrays(obj), *scalars, "rng"}.difference(state, derived))
    if missing:
        raise ValueError(f"snapshot of a {kind} lacks {missing}: not a state_dict() of "
                         "this version (a partial restore would not continue the saved run)")
    try:
        type(obj.rng.bit_generator)().state = state["rng"]
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"snapshot of a {kind}: its 'rng' is not a "
                         f"{type(obj.rng.bit_generator).__name__} state ({exc})") from None
    for key, bound in scalars.items():
        value = state[key]
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < bound:
            raise ValueError(f"snapshot field {key!r} of a {kind} must be an integer in [0, {bound}), "
                             f"got {value!r}")
    for key, value in state.items():
        if key in retired or key in scalars or key == "rng":
            continue
        target = getattr(obj, key, None)
        if not isinstance(target, np.ndarray) or target.shape != np.shape(value):
            raise ValueError(f"snapshot field {key!r} does not fit this {kind} "
                             f"(expected shape {getattr(target, 'shape', None)}, got {np.shape(value)})")
        if np.asarray(value).dtype.kind not in NUMBER_KINDS:
            raise ValueError(f"snapshot field {key!r} of a {kind} is not numbers "
                             f"({np.asarray(value).dtype})")


def restore(obj: Any, state: dict[str, Any], scalars: Mapping[str, int] = {}, retired: Iterable[str] = (),
            derived: Iterable[str] = ()) -> None:
    """:func:`check` ``state``, then load it into ``obj`` in place."""
    check(obj, state, scalars, retired, derived)
    retired = set(retired)
    for key, value in state.items():
        if key in retired:
            continue
        if key == "rng":
            obj.rng.bit_generator.state = value
        elif key in scalars:
            setattr(obj, key, int(value))
        else:
            getattr(obj, key)[...] = value
