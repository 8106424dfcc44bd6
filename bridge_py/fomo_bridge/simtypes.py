"""Names for the simulator objects the worker passes around. robosuite and LIBERO carry no type
hints, so these are aliases of Any: they say what a value is without claiming a checked type."""

from typing import Any, TypeAlias

# A robosuite / LIBERO environment (`OffScreenRenderEnv` and the classes it wraps).
SimEnv: TypeAlias = Any
# One of a robosuite model's objects (`MujocoObject`).
SimObject: TypeAlias = Any
