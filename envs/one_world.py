"""What the one-world front-ends (PettingZoo, Gymnasium) share: Gymnasium's seeding rule, and
copies that leave their renderer behind."""

from __future__ import annotations

from typing import Optional


class OneWorldEnv:
    """Mixed into an env that holds a one-world ``task`` and a lazily made renderer ``_view``."""

    _view = None  # a WorldRenderer or WorldViewer, made by the first render()
    _has_reset = False

    def _seed_for_reset(self, seed: Optional[int]) -> None:
        """Gymnasium's rule: a seed reseeds, and so does the first reset without one, from fresh
        entropy. Vector envs copy an env by pickling before its first reset: without the second
        part every copy would replay the same commands, clips and randomisation."""
        if seed is not None or not self._has_reset:
            self.task.seed(seed)
        self._has_reset = True

    def __getstate__(self) -> dict:
        """A copy without the renderer (an OpenGL context cannot be copied); ``render()`` makes a
        new one for the copy."""
        state = self.__dict__.copy()
        state["_view"] = None
        return state

    def _close_view(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None
