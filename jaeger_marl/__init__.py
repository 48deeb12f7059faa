"""jaeger_marl: the JAEGER dual-level humanoid whole-body controller as a two-agent problem.

Importing the package is cheap and needs only the core dependencies; subpackages load lazily.
``jaeger_marl.parallel_env(robot="h1", mode="root", ...)`` makes the PettingZoo env.
"""

__version__ = "0.1.0"


class MissingExtra(ImportError):
    """An optional group of dependencies (an extra) is not installed; the message names it and
    the pip command, and the command line reports it in one line."""


class RenderingUnavailable(RuntimeError):
    """MuJoCo could not make an OpenGL context for offscreen frames (no display, and MUJOCO_GL
    not set to a headless backend); the message says what to set, and the command line reports
    it in one line."""


class TrainingDiverged(RuntimeError):
    """An update left non-finite parameters; the run stopped before saving or acting on them
    (the command line reports it in one line)."""


class ExportRefused(RuntimeError):
    """An exported graph did not act as the torch policy does, or the policy gave nothing to
    compare it with; nothing was written (the command line reports it in one line)."""


def parallel_env(*args, **kwargs):
    """Shortcut for :func:`jaeger_marl.envs.humanoid_wbc_v0.parallel_env`."""
    from .envs import humanoid_wbc_v0

    return humanoid_wbc_v0.parallel_env(*args, **kwargs)
