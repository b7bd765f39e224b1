"""blimp: control stack for an indoor blimp robot (library: algorithms and the bus/timing layer)."""

__version__ = "0.1.0"
