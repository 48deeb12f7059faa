"""Reading ``.npz`` files the same way everywhere: errors name the file and the field."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np


@contextmanager
def open_npz(path: str | Path, what: str, required: Sequence[str] = ()) -> Iterator[np.lib.npyio.NpzFile]:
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
        yield data
