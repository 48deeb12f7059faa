"""One place that imports torch for the motion package, with an error that names the extra."""

from __future__ import annotations

from .. import MissingExtra


def require_torch():
    """Return the torch module, or raise a MissingExtra saying how to install it."""
    try:
        import torch
    except ImportError as exc:  # pragma: no cover - exercised only without torch installed
        raise MissingExtra("retargeting with the IK teacher or training the MLP needs torch: "
                           "pip install 'jaeger-marl[retarget]'") from exc
    return torch
