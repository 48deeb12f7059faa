"""jaeger_marl: the JAEGER dual-level humanoid whole-body controller as a two-agent problem.

Importing the package is cheap and needs only the core dependencies; subpackages load lazily.
"""

__version__ = "0.1.0"
