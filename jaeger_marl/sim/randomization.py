"""Per-world domain randomisation, the paper's table (appendix, "Domain Randomizations").

Every term is a range (or ``None`` to switch it off) and is sampled per world, per reset, from the
simulator's seeded generator. Model-level terms are written into that world's own ``MjModel``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Optional

import mujoco
import numpy as np

Range = Optional[tuple[float, float]]
# What ModelRandomizer draws per world; BatchSim keeps one [N, ...] array of each, by these names.
DYNAMICS_FIELDS = ("friction", "mass_scale", "base_com_offset", "kp_scale", "kd_scale")
_SCALAR_DRAWS = ("friction", "control_delay")  # one number per world


@dataclass(frozen=True)
class Randomization:
    """Ranges of the randomised quantities; ``None`` disables a term.

    friction: sliding friction of every geom of the world (MuJoCo takes the max of a pair, so this
      is the effective foot-ground friction). base_com_offset: added to each axis of the base CoM, m.
    link_mass_scale: per-link factor on mass and inertia. kp_scale / kd_scale: per-joint factors on
    the servo gains. control_delay: seconds between a target being issued and applied.
    push_interval / push_velocity: every ``push_interval`` s the base gets a horizontal velocity
    kick of ``push_velocity`` m/s in a random direction.
    """

    friction: Range = (0.2, 1.1)
    base_com_offset: Range = (-0.1, 0.0)
    link_mass_scale: Range = (0.7, 1.3)
    kp_scale: Range = (0.75, 1.25)
    kd_scale: Range = (0.75, 1.25)
    control_delay: Range = (0.020, 0.060)
    push_interval: Optional[float] = 5.0
    push_velocity: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("push_interval", "push_velocity") or value is None:  # not ranges
                continue
            # A list or array is a range too (a frozen field is set through object.__setattr__).
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"randomization.{f.name}: give a (low, high) pair or None, "
                                 f"got {value!r}") from None
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ValueError(f"randomization.{f.name}: invalid range {value}")
            object.__setattr__(self, f.name, (lo, hi))
        # Lower bounds that keep the physics meaningful: a scale or friction below them makes
        # every world diverge or its servos push the wrong way.
        for name, lowest, strict in (("control_delay", 0.0, False), ("friction", 0.0, False),
                                     ("link_mass_scale", 0.0, True), ("kp_scale", 0.0, True),
                                     ("kd_scale", 0.0, False)):
            value = getattr(self, name)
            if value is not None and (value[0] <= lowest if strict else value[0] < lowest):
                raise ValueError(f"randomization.{name} must be {'>' if strict else '>='} {lowest:g}, "
                                 f"got {value}")
        if self.push_interval is not None and not (np.isfinite(self.push_interval) and self.push_interval > 0):
            raise ValueError(f"randomization.push_interval must be a finite time > 0 or None (no pushes), "
                             f"got {self.push_interval}")
        if not (np.isfinite(self.push_velocity) and self.push_velocity >= 0):
            raise ValueError(f"randomization.push_velocity must be a finite speed >= 0, got {self.push_velocity}")

    @classmethod
    def off(cls) -> "Randomization":
        """No randomisation at all: the nominal robot."""
        return cls(friction=None, base_com_offset=None, link_mass_scale=None, kp_scale=None,
                   kd_scale=None, control_delay=None, push_interval=None)


class ModelRandomizer:
    """Draws each reset world's dynamics and control delay, and writes the dynamics into its
    model, always starting from the nominal values."""

    def __init__(self, nominal: mujoco.MjModel, base_body: int, config: Randomization):
        self.config = config
        self.base_body = base_body
        self._friction = nominal.geom_friction[:, 0].copy()
        self._mass = nominal.body_mass.copy()
        self._inertia = nominal.body_inertia.copy()
        self._ipos = nominal.body_ipos.copy()
        self._gain = nominal.actuator_gainprm[:, 0].copy()
        self._bias = nominal.actuator_biasprm[:, :3].copy()
        # What sample() draws per world, in this order: (name drawn, Randomization field, numbers).
        draws = (("mass_scale", "link_mass_scale", nominal.nbody - 1), ("friction", "friction", 1),
                 ("base_com_offset", "base_com_offset", 3), ("kp_scale", "kp_scale", nominal.nu),
                 ("kd_scale", "kd_scale", nominal.nu), ("control_delay", "control_delay", 1))
        self._draws = [(name, getattr(config, field), size) for name, field, size in draws
                       if getattr(config, field) is not None]
        self._width = sum(size for _, _, size in self._draws)

    @property
    def touches_model(self) -> bool:
        """Whether any drawn term is one of the model's dynamics (the control delay is not)."""
        return any(name in DYNAMICS_FIELDS for name, _, _ in self._draws)

    def nominal(self, model: mujoco.MjModel) -> dict[str, Any]:
        """The unrandomised robot's dynamics, the values of the terms :meth:`sample` draws for a
        model (factor 1, offset 0)."""
        return {"friction": float(self._friction.max()), "mass_scale": np.ones(model.nbody - 1),
                "base_com_offset": np.zeros(3), "kp_scale": np.ones(model.nu), "kd_scale": np.ones(model.nu)}

    def sample(self, rng: np.random.Generator, worlds: int) -> dict[str, np.ndarray]:
        """Draw ``worlds`` worlds' dynamics and control delays: ``{term: [worlds, ...]}`` for the
        terms that are on (friction and the delay [worlds], in s). One generator call gives the
        numbers that one ``uniform`` call per world and term gave, world by world in
        ``self._draws`` order: after a physics step each numpy call costs µs."""
        if not self._width:
            return {}
        u = rng.random((worlds, self._width))
        drawn, col = {}, 0
        for name, (low, high), size in self._draws:
            values = low + (high - low) * u[:, col:col + size]
            drawn[name] = values[:, 0] if name in _SCALAR_DRAWS else values
            col += size
        return drawn

    def write(self, model: mujoco.MjModel, drawn: dict[str, Any]) -> None:
        """Set ``model``'s dynamics to the nominal values modified by ``drawn``."""
        scale = np.concatenate([[1.0], drawn["mass_scale"]])  # the world body keeps its (zero) mass
        model.geom_friction[:, 0] = drawn["friction"] if self.config.friction else self._friction
        model.body_mass[:] = self._mass * scale
        model.body_inertia[:] = self._inertia * scale[:, None]
        model.body_ipos[:] = self._ipos
        model.body_ipos[self.base_body] += drawn["base_com_offset"]
        model.actuator_gainprm[:, 0] = self._gain * drawn["kp_scale"]
        model.actuator_biasprm[:, 1] = self._bias[:, 1] * drawn["kp_scale"]
        model.actuator_biasprm[:, 2] = self._bias[:, 2] * drawn["kd_scale"]
