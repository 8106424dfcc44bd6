"""robosuite's hard reset, byte for byte, without rebuilding the simulator.

LIBERO's envs (and LIBERO-Plus' and LIBERO-PRO's, built on them) reset with robosuite's hard reset:
the scene XML is generated again and compiled into a new model, a new MjSim is made and, at the next
render, a new offscreen GL context: 1.5-4 s here, most of an episode's fixed cost. None of that
changes the scene. The compiled model is the same every time except for what LIBERO's reset itself
writes into it: the fixtures' `body_pos` / `body_quat` (it places them; and before placing, it reads
sites of the current placement through `mj_step1`, so the old values matter). A new MjData differs
from a reset one only through the `mj_forward` calls a new sim gets before the reset proper (one in
`_initialize_sim`, one when the offscreen render context is created): MuJoCo 3 warm-starts the
constraint solver from the previous forward's accelerations, so skipping them moves later states
in the last bits.

The hard reset also makes the scene's Python objects anew (`_load_model`: objects, robots, the
placement samplers, which keep state from their last draw: without this, libero_spatial task 4's
fixtures land millimetres away), which is cheap (~20 ms) and draws nothing from the RNG.

The in-place reset therefore makes the Python objects anew, checks that their XML is the one the sim
was compiled from (else it falls back to the hard reset), puts the compiled `body_pos` / `body_quat`
back, resets the data and makes the same forward calls, then runs robosuite's own reset with
`hard_reset` off, which samples the placements from numpy's global RNG exactly as the hard reset
does. Checked against hard resets,
bytes of states and renders, in bridge_py/tests/test_in_place_reset.py and, through the worker,
against the reference loop's own calls in test_reference_loop.py.

It holds only while nothing but LIBERO's reset changed the model since its compile: a native
perturbation (perturb.py) writes cameras, lights, materials and textures, so after one the next
reset is a hard one again (`model_changed`). The compile is the env's construction or its last hard
reset: `record_compiles` keeps its placement arrays, so even the first reset after a build is made
in place.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Compiled:
    """What an env's sim was compiled from, and the placement arrays the compile gave."""

    xml: str
    body_pos: np.ndarray
    body_quat: np.ndarray


def record_compiles() -> None:
    """Makes every robosuite env keep what its compile gave (`_fomo_compiled`), from its
    construction on: robosuite's `_initialize_sim` wrapped once per process, before any env of ours
    is built (so that the first reset after a build can be made in place too)."""
    from robosuite.environments.base import MujocoEnv

    if getattr(MujocoEnv._initialize_sim, "records_compiles", False):
        return
    original = MujocoEnv._initialize_sim

    def initialize_sim(self: Any, xml_string: str | None = None) -> None:
        original(self, xml_string)
        model = self.sim.model
        self._fomo_compiled = Compiled(xml_string or self.model.get_xml(), model.body_pos.copy(), model.body_quat.copy())

    initialize_sim.records_compiles = True  # type: ignore[attr-defined]
    MujocoEnv._initialize_sim = initialize_sim


class InPlaceReset:
    """Resets one env (a LIBERO `OffScreenRenderEnv` built after `record_compiles()`)."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.inner = env.env
        if not hasattr(self.inner, "_fomo_compiled"):
            raise RuntimeError("the env was built before record_compiles(): its compiled placement is unknown")
        # Set by the owner when it writes to the model (a perturbation): the next reset is hard.
        self.model_changed = False

    def reset(self) -> bool:
        """One `env.reset()`; True if it was made in place, False if robosuite rebuilt the sim."""
        compiled: Compiled = self.inner._fomo_compiled
        if not self.model_changed:
            # The hard reset's Python side, which is cheap and draws nothing from the RNG: the scene's
            # objects, robots and placement samplers made anew (the samplers keep state from their
            # last draw). Its XML must be the compiled one, or the scene is not the same.
            self.inner._load_model()
        if self.model_changed or self.inner.model.get_xml() != compiled.xml:
            self.env.reset()
            self.model_changed = False
            return False
        sim = self.inner.sim
        sim.model.body_pos[:], sim.model.body_quat[:] = compiled.body_pos, compiled.body_quat
        # The forwards a new sim gets: _initialize_sim's, and the render context's, which the reset
        # makes itself if the sim has none yet.
        context = self.inner.has_offscreen_renderer and sim._render_context_offscreen is not None
        forwards = 2 if context else 1

        def as_if_new() -> None:
            type(sim).reset(sim)
            for _ in range(forwards):
                sim.forward()

        sim.reset = as_if_new
        self.inner.hard_reset = False
        try:
            self.env.reset()
        finally:
            self.inner.hard_reset = True
            del sim.reset
        return True
