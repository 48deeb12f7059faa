"""What the one-world front-ends (PettingZoo, Gymnasium) share: Gymnasium's seeding rule, and
``render`` with a lazily made renderer that copies leave behind."""

from __future__ import annotations

from typing import Optional

import gymnasium

from jaeger_marl.task.core import checked_seed


class OneWorldEnv:
    """Mixed into an env that holds a one-world ``task`` and a ``render_mode``."""

    _view = None  # a WorldRenderer or WorldViewer, made by the first render()
    _has_reset = False

    def _begin_reset(self, seed: Optional[int]) -> Optional[int]:
        """A reset's first part, returning the seed as a Python int (or None). A closed env and a
        bad seed are refused before anything changes. Then Gymnasium's rule: a seed reseeds, and
        so does the first reset without one, from fresh entropy. Vector envs copy an env by
        pickling before its first reset: without the second part every copy would replay the
        same commands, clips and randomisation."""
        self.task.sim.check_open("reset()")
        seed = checked_seed(seed)
        if seed is not None or not self._has_reset:
            self.task.seed(seed)
        self._has_reset = True
        return seed

    def __getstate__(self) -> dict:
        """A copy without the renderer (an OpenGL context cannot be copied); ``render()`` makes a
        new one for the copy."""
        state = self.__dict__.copy()
        state["_view"] = None
        return state

    def render(self):
        """The world in ``render_mode``: an RGB frame ("rgb_array"), or shown in the viewer
        ("human", None returned). The renderer or viewer is made on the first call. Without a
        render mode, a warning and None."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from jaeger_marl.sim.render import WorldRenderer, WorldViewer

        if self._view is None:
            self._view = (WorldRenderer if self.render_mode == "rgb_array" else WorldViewer)(self.task.sim)
        if self.render_mode == "rgb_array":
            return self._view.render(0)
        self._view.show(0)
        return None

    def _close_view(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None
