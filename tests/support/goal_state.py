"""Writes an init state of libero_goal task 8 ("put the bowl on the plate") in which the goal already
holds: the bowl is lifted out of its official init state 0 and set down on the plate.

Used by the success-path test: the harness must then report success through LIBERO's real BDDL
check, on the first policy step after warm-up. Usage: python goal_state.py OUT.json
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
os.environ.setdefault("LIBERO_CONFIG_PATH", os.path.join(sys.prefix, "fomo-config", "libero"))

import numpy as np  # noqa: E402

from fomo_bridge.libero_env import LiberoTask  # noqa: E402

SUITE, TASK, BOWL, PLATE = "libero_goal", 8, "akita_black_bowl_1", "plate_1"


def main(out: str) -> None:
    task = LiberoTask(SUITE, TASK, cameras=[], height=32, width=32, horizon=100)
    task.reset(init_state_index=0, seed=7)
    env = task.env.env
    sim = env.sim
    plate_pos = sim.data.body_xpos[sim.model.body_name2id(env.objects_dict[PLATE].root_body)].copy()
    joint = env.objects_dict[BOWL].joints[-1]
    qpos = sim.data.get_joint_qpos(joint).copy()
    qpos[:3] = plate_pos + np.array([0.0, 0.0, 0.03])
    sim.data.set_joint_qpos(joint, qpos)
    sim.forward()
    state = task.sim_state()
    # Sanity check before handing it over: the goal must hold once the bowl has settled.
    task.reset(0, 7, init_state=state)
    task.step(np.array([[0, 0, 0, 0, 0, 0, -1.0]] * 10))
    if not task.success():
        raise SystemExit("constructed state does not satisfy the goal")
    with open(out, "w") as f:
        json.dump([state.tolist()], f)
    task.close()


if __name__ == "__main__":
    main(sys.argv[1])
