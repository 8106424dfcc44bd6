"""Reads a `fomo-eval demos` file the way robomimic's SequenceDataset / LIBERO's training code do
(data/demo_* groups, num_samples, obs/<key>, actions, env_args JSON) and replays demo_0's actions
in a freshly built env from its stored init state: LIBERO's own validity check for a demonstration
(the replay must reach the goal). Prints a JSON summary. Usage: check_demos.py FILE SUITE TASK_INDEX"""

import json
import os
import sys
import tempfile

import h5py
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))

from fomo_bridge.libero_env import LiberoTask  # noqa: E402


def main(path: str, suite: str, task_index: int) -> None:
    out: dict = {"demos": [], "errors": []}
    with h5py.File(path, "r") as f:
        data = f["data"]
        env_args = json.loads(data.attrs["env_args"])
        out["env_name"] = env_args["env_name"]
        out["camera_names"] = env_args["env_kwargs"]["camera_names"]
        out["language"] = json.loads(data.attrs["problem_info"])["language_instruction"]
        out["image_convention"] = data.attrs["macros_image_convention"]
        demos = sorted(data.keys(), key=lambda k: int(k.split("_")[1]))
        total = 0
        for key in demos:
            g = data[key]
            n = int(g.attrs["num_samples"])
            total += n
            shapes = {k: list(g["obs"][k].shape) for k in g["obs"]}
            for k, shape in shapes.items():
                if shape[0] != n:
                    out["errors"].append(f"{key}/obs/{k} has {shape[0]} rows, num_samples {n}")
            for k in ("actions", "states", "robot_states", "rewards", "dones"):
                if g[k].shape[0] != n:
                    out["errors"].append(f"{key}/{k} has {g[k].shape[0]} rows, num_samples {n}")
            if not np.array_equal(g["states"][0], g.attrs["init_state"]):
                out["errors"].append(f"{key}: states[0] differs from the init_state attribute")
            actions, dones = list(g["actions"].shape), int(g["dones"][()].sum())
            out["demos"].append({"key": key, "num_samples": n, "obs": shapes, "actions": actions, "dones_sum": dones})
        out["total_matches"] = bool(total == int(data.attrs["total"])) and len(demos) == int(data.attrs["num_demos"])
        first = data[demos[0]]
        actions = np.array(first["actions"][()])
        init_state = np.array(first.attrs["init_state"])
        out["agentview_std"] = float(np.array(first["obs"]["agentview_rgb"][0]).std())

    task = LiberoTask(suite, task_index, [], 32, 32, len(actions) + 50)
    task.reset(0, 0, init_state=init_state)
    done_at = None
    for i, a in enumerate(actions):
        if task.step(a[None, :]).done:
            done_at = i + 1
            break
    out["replay_done_at"] = done_at
    out["replay_success"] = bool(task.success())
    task.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
