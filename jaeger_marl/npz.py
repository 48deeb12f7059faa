"""Reading ``.npz`` files the same way everywhere: errors name the file and the field."""

from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np


class NpzFields:
    """An open archive's fields (``files``, ``data[name]``); a field that cannot be read (stored
    as Python objects, corrupt) raises a ValueError naming the file and the field."""

    def __init__(self, data: np.lib.npyio.NpzFile, path: Path):
        self._data, self._path = data, path
        self.files = data.files

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self._data[name]
        except ValueError as exc:  # e.g. an object array, which allow_pickle=False refuses
            raise ValueError(f"{self._path}: field {name!r} cannot be read ({exc}); store it as "
                             f"a plain numeric or string array") from None

    def names(self, field: str, ndim: int | None = None) -> tuple[str, ...]:
        """A text field, flattened into names (bytes decoded); ``ndim``: the dimensions it must have."""
        array = self[field]
        if ndim is not None and array.ndim != ndim:
            raise ValueError(f"{self._path}: field {field!r} must be {ndim}-D, got shape {array.shape}")
        if array.dtype.kind not in "US":
            raise ValueError(f"{self._path}: {field} must hold text, got dtype {array.dtype}")
        try:
            return tuple(v.decode() if isinstance(v, bytes) else v for v in array.reshape(-1).tolist())
        except UnicodeDecodeError as exc:
            raise ValueError(f"{self._path}: {field} is not UTF-8 text ({exc})") from None

    def frame_rate(self, field: str) -> float:
        """A field holding one frame rate: a single finite real number > 0 (not complex or text)."""
        array = self[field]
        rate = float(array.reshape(-1)[0]) if array.size == 1 and array.dtype.kind in "iuf" else math.nan
        if not 0 < rate < math.inf:  # NaN fails too
            raise ValueError(f"{self._path}: field {field!r} must be one real number (frames per second: "
                             f"one finite number > 0), got {array.reshape(-1)[:4].tolist()} ({array.dtype})")
        return rate

    def name(self, field: str) -> str:
        """A text field holding exactly one name (a 0-d or one-element array)."""
        names = self.names(field)
        if len(names) != 1:
            raise ValueError(f"{self._path}: {field} must be one name, got {list(names)[:4]}")
        return names[0]


@contextmanager
def open_npz(path: str | Path, what: str, required: Sequence[str] = ()) -> Iterator[NpzFields]:
    """The open archive at ``path`` (a ``what``, e.g. "motion library"), checked to exist, to be
    an npz and to hold every ``required`` field; FileNotFoundError / ValueError otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # zipfile/pickle errors: not an npz at all
        raise ValueError(f"{path}: not a readable .npz {what} ({exc})") from exc
    with data:
        missing = [k for k in required if k not in data.files]
        if missing:
            raise ValueError(f"{path}: missing field(s) {missing}; a {what} needs {list(required)} "
                             f"(the file has {data.files})")
        yield NpzFields(data, path)
