"""One LIBERO task in one MuJoCo simulator, stepped and rendered on request.

Determinism and the reset schedule (docs/evaluation.md): LIBERO re-places fixtures with numpy's global
RNG on every reset, and the reference loop seeds once per task and resets once per trial, so trial k
sits in the scene of the (k+1)-th reset after `env.seed(seed)`. With the `reference` schedule the
worker reaches exactly that scene: it keeps its env per task and scene and, for trial k, resets it
until it has been reset k+1 times since it was built and seeded (rebuilding first if it is already
past that count). Stepping does not consume the RNG, so what ran in between does not matter: an
episode is a pure function of (task, scene, trial, init state, seed), whichever worker runs it and
whatever ran before. Resets are made in place (in_place_reset.py): byte-identical to robosuite's
hard reset without recompiling the model. The `rebuild` schedule (runs made before it
existed) builds and seeds a new env for every episode: every trial in trial 0's scene.

Rendering: camera observables are left out of robosuite (use_camera_obs=False) and cameras are rendered
on demand with sim.render, the same call robosuite's camera sensor makes, so steps inside an action
chunk cost physics only. The image is taken when robosuite's camera observable would have sampled it
(docs/evaluation.md, "Observation timing"): robosuite samples every observable inside env.step, right
after one physics substep (the 24th of 25 in LIBERO), not after the step returns. A step whose
observation will be rendered arms a capture; a hook on the env's observable update renders the cameras
the moment the (always present) proprio observable samples, so the image and the state are of the same
instant, as in the reference loop with use_camera_obs=True. Images are returned exactly as MuJoCo
renders them (OpenGL origin: upside down); flips and resizes are the orchestrator's job.

Shared envs (LIBERO-Plus): instances of one `env_group` (the orchestrator's: same scene and camera
view, any robot variant and sensor noise) compile to the same model, so a worker that has the env of
one serves the next with it (`adopt`) instead of building another: it switches the arm to the
instance's variant (robosuite makes the robots anew from `robot_names` on every reset), seeds the
env as a fresh build leaves it, and resets it in place. Byte-identical to a fresh build of the
instance (bridge_py/tests/test_liberoplus_loop.py); the in-place reset falls back to robosuite's
hard reset if the model is not the compiled one.

LIBERO-PRO instances run through the `liberopro` package's own env class (it registers the objects
its folders add), with their folder's BDDL and init-state files and nothing done on top.

LIBERO-Plus instances run through the `liberoplus` package's own env class (it parses the camera,
robot and noise suffixes of the instance name) and calls it as the published loop does (a Robot
instance included: reset() at the variant's joints, which builds the arm controller there, then the
base task's init state, whose arm joints the warm-up turns toward the variant's hand pose;
docs/liberoplus.md). One thing is done on top of it, recorded in docs/liberoplus.md: the wrapper's
own sensor noise is switched off and the orchestrator has the images corrupted by upstream's own
functions with its documented seeding instead (`corrupt`, sensor_noise.py).
"""

from __future__ import annotations

import importlib
import os
import random
import re
import sys
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import perturb
from .in_place_reset import InPlaceReset, record_compiles
from .demos import DemoBuffer, task_attrs, write_part
from .expert import Expert
from .goal_facts import GoalWatch
from .init_states import load_init_states
from .libero_tasks import TaskInfo, suite_tasks
from .liberoplus_tasks import InstanceInfo
from .liberoplus_tasks import instance as liberoplus_instance
from .liberopro_tasks import instance as liberopro_instance

BENCHMARKS = ("libero", "liberoplus", "liberopro")
RESET_SCHEDULES = ("reference", "rebuild")

PROPRIO_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos")

# The observable whose sampling moment stands for the camera observables' (same rate, same life).
CLOCK_OBSERVABLE = "robot0_eef_pos"


@dataclass
class StepResult:
    executed: int
    done: bool
    reward: float


class LiberoTask:
    def __init__(
        self,
        suite: str,
        task_index: int,
        cameras: list[str],
        height: int,
        width: int,
        horizon: int,
        benchmark: str = "libero",
        liberoplus: dict[str, Any] | None = None,
        liberopro: dict[str, Any] | None = None,
    ) -> None:
        """`liberoplus` / `liberopro`: for those benchmarks, the instance as `load_task` describes it."""
        if benchmark not in BENCHMARKS:
            raise ValueError(f"unknown benchmark {benchmark!r}; known: {', '.join(BENCHMARKS)}")
        self.benchmark = benchmark
        self.info: TaskInfo | InstanceInfo
        if benchmark == "liberoplus":
            if liberoplus is None:
                raise ValueError("a liberoplus task needs its instance (load_task's `liberoplus` field)")
            self.info = liberoplus_instance(suite, task_index, liberoplus)
        elif benchmark == "liberopro":
            if liberopro is None:
                raise ValueError("a liberopro task needs its instance (load_task's `liberopro` field)")
            self.info = liberopro_instance(suite, task_index, liberopro)
        else:
            tasks = suite_tasks(suite)
            if not 0 <= task_index < len(tasks):
                raise IndexError(f"{benchmark} {suite} has tasks 0..{len(tasks) - 1}, not {task_index}")
            self.info = tasks[task_index]
        self.cameras = list(cameras)
        self.height, self.width = height, width
        self.horizon = horizon
        single = isinstance(self.info, InstanceInfo) and self.info.single_init_state
        self.init_states = load_init_states(self.info.init_states_file, single=single)
        self.env = None
        self.resetter: InPlaceReset | None = None
        # What the env was built for (scene file, its text, seed) and how often it was reset since.
        self.env_key: tuple[str, str, int] | None = None
        self.resets = 0
        self.rebuilt = False
        # `reset(drawn=True)`: the nearest official init state to the drawn scene (for the reply).
        self.drawn_scene: dict | None = None
        # An env taken over from another instance of its env group: seeded anew before its first reset.
        self.adopted = False
        self.obs: dict[str, np.ndarray] = {}
        self.pending_textures: dict[int, np.ndarray] = {}
        # Images rendered at the last observable sampling point, valid until the next step or reset.
        self.captured: dict[str, np.ndarray] = {}
        self.capture_armed = False
        # This episode's goal facts (goal_facts.py), from its reset on.
        self.watch: GoalWatch | None = None
        self.expert: Expert | None = None
        self.demo: DemoBuffer | None = None
        self._scratch = os.path.join(tempfile.gettempdir(), f"fomo-bddl-{os.getpid()}")

    def _env_class(self) -> type:
        # Heavy imports, only once a task is loaded. Both packages read LIBERO_CONFIG_PATH when
        # first imported; each gets its own directory (they would overwrite each other's config).
        if self.benchmark == "libero":
            from libero.libero.envs import OffScreenRenderEnv

            return OffScreenRenderEnv
        saved = os.environ.get("LIBERO_CONFIG_PATH")
        os.environ["LIBERO_CONFIG_PATH"] = os.environ.get(f"FOMO_{self.benchmark.upper()}_CONFIG_PATH", saved or "")
        try:
            envs = importlib.import_module(f"{self.benchmark}.{self.benchmark}.envs")
        finally:
            if saved is not None:
                os.environ["LIBERO_CONFIG_PATH"] = saved
        return envs.OffScreenRenderEnv

    def _build(self, seed: int, bddl_file: str | None = None) -> None:
        OffScreenRenderEnv = self._env_class()
        self.close()
        self.rebuilt = True
        np.random.seed(seed)
        random.seed(seed)
        record_compiles()
        try:
            self.env = OffScreenRenderEnv(
                bddl_file_name=bddl_file or self.info.bddl_file,
                camera_names=self.cameras or ["agentview"],
                camera_heights=self.height,
                camera_widths=self.width,
                use_camera_obs=False,
                horizon=self.horizon,
            )
        except Exception as exc:
            raise explain_render_failure(exc) from exc
        if hasattr(self.env, "noise"):
            # LIBERO-Plus' wrapper would corrupt camera observations itself, from one numpy stream
            # per instance; the orchestrator has our renders corrupted, seeded per frame, with the
            # `corrupt` request instead.
            self.env.noise = 0
        self.resetter = InPlaceReset(self.env)
        self._hook_observable_update()

    def _hook_observable_update(self) -> None:
        """Renders the cameras, when a capture is armed, inside the observable update in which the
        clock observable samples: the moment robosuite's camera observables would have rendered."""
        assert self.env is not None
        inner = self.env.env
        # An adopted env's hook was another task's: hook the original update, not that one.
        original = getattr(inner._update_observables, "unhooked", inner._update_observables)

        def update(force: bool = False) -> None:
            clock = inner._observables[CLOCK_OBSERVABLE]
            before = clock._current_observed_value
            original(force)
            if self.capture_armed and clock._current_observed_value is not before:
                self.capture_armed = False
                self.captured = {cam: self._render_raw(cam) for cam in self.cameras}

        update.unhooked = original  # type: ignore[attr-defined]
        inner._update_observables = update

    def adopt(self, other: LiberoTask) -> bool:
        """Takes `other`'s env if both are instances of one env group with the same cameras, image
        size and horizon (what else the env is built from); True if it did. `other` is left without."""
        mine, theirs = self.info, other.info
        same = (
            isinstance(mine, InstanceInfo)
            and isinstance(theirs, InstanceInfo)
            and bool(mine.env_group)
            and (mine.suite, mine.env_group) == (theirs.suite, theirs.env_group)
            and (self.cameras, self.height, self.width, self.horizon) == (other.cameras, other.height, other.width, other.horizon)
        )
        if not same or other.env is None or other.env_key is None:
            return False
        self.env, self.resetter, other.env, other.resetter = other.env, other.resetter, None, None
        _, text, seed = other.env_key
        self.env_key, self.resets, self.adopted = (self._env_group_key(), text, seed), other.resets, True
        other.env_key = None
        self._hook_observable_update()
        return True

    def _env_group_key(self) -> str:
        """What `_reach_scene` keys an env by: the env group where there is one, else the scene file."""
        return self.info.env_group if isinstance(self.info, InstanceInfo) and self.info.env_group else self.info.bddl_file

    def _reseed_adopted(self, seed: int) -> None:
        """Leaves an adopted env as a fresh build of this instance would be before its first reset:
        this instance's arm (upstream's wrapper names the variant `Panda<k>`), numpy and Python seeded."""
        assert self.env is not None and isinstance(self.info, InstanceInfo)
        inner = self.env.env
        arm = re.sub(r"\d+$", "", inner.robot_names[0]) + (str(self.info.robot_variant) if self.info.robot_variant else "")
        inner.robot_names = [arm]
        random.seed(seed)
        self.env.seed(seed)
        self.resets, self.adopted = 0, False

    def _regenerate_obs(self) -> dict:
        """`regenerate_obs_from_state` without its side effect on observation timing: the forced
        observable update it makes advances every observable's sampling clock by one substep, which
        would move all later samples (and images) one substep earlier than the reference loop's.
        Used where fomo-eval sets state that the reference loop does not (perturbations)."""
        assert self.env is not None
        observables = self.env.env._observables.values()
        clocks = [(o, o._time_since_last_sample, o._sampled, o._current_delay) for o in observables]
        obs = self.env.regenerate_obs_from_state(self.env.sim.get_state().flatten())
        for o, t, sampled, delay in clocks:
            o._time_since_last_sample, o._sampled, o._current_delay = t, sampled, delay
        return obs

    def reset(
        self,
        init_state_index: int,
        seed: int,
        init_state: np.ndarray | None = None,
        perturbation: dict | None = None,
        demo: bool = False,
        trial: int = 0,
        schedule: str = "reference",
        drawn: bool = False,
    ) -> dict:
        """Official order: seed, reset, then set the fixed init state; then the harness's own
        perturbation, if any (perturb.py). Returns what the perturbation did.

        `drawn`: keep the scene this reset drew from the BDDL's placement regions (objects and
        fixtures, from the env's seed and its reset count) instead of setting a fixed init state:
        a scene no official init state holds (`demos --scenes drawn`). `self.drawn_scene` then says
        how far it is from the nearest official one."""
        if schedule not in RESET_SCHEDULES:
            raise ValueError(f"unknown reset schedule {schedule!r}; known: {', '.join(RESET_SCHEDULES)}")
        self.drawn_scene = None
        if drawn and (init_state is not None or perturbation):
            raise ValueError("a drawn scene takes no init state and no perturbation")
        if init_state is None and not 0 <= init_state_index < len(self.init_states):
            raise IndexError(f"task has init states 0..{len(self.init_states) - 1}, not {init_state_index}")
        layout = (perturbation or {}).get("layout") or {}
        distractors: list[str] = []
        scene, text = self.info.bddl_file, ""
        if int(layout.get("distractors", 0)) > 0:
            # Distractor objects need a scene that has them: the task's BDDL with objects added.
            with open(self.info.bddl_file, encoding="utf-8") as f:
                text, distractors = perturb.with_distractors(f.read(), layout)
            os.makedirs(self._scratch, exist_ok=True)
            scene = os.path.join(self._scratch, os.path.basename(self.info.bddl_file))
            with open(scene, "w", encoding="utf-8") as f:
                f.write(text)
        key = (self._env_group_key() if scene == self.info.bddl_file else scene, text, seed)
        self._reach_scene(key, scene, trial if schedule == "reference" else 0, fresh=schedule == "rebuild")
        assert self.env is not None
        if drawn:
            self.drawn_scene = self._nearest_official(self.sim_state())
            # The reset's own observation, regenerated without moving the observables' clocks.
            self.obs = self._regenerate_obs()
            self.pending_textures = {}
            self.captured, self.capture_armed = {}, False
            self.expert = None
            self.demo = DemoBuffer() if demo else None
            return {}
        if init_state is None:
            init_state = self.init_states[init_state_index]
        if distractors:
            init_state = perturb.extend_state(self.env, np.asarray(init_state, dtype=np.float64), distractors)
        # A LIBERO-Plus Robot instance as the published loop starts it: reset() put the arm at the
        # variant's joints and built its controller there; the init state overwrites the joints
        # with the base task's, and the controller keeps the variant's goals (docs/liberoplus.md).
        self.obs = self.env.set_init_state(init_state)
        self.pending_textures = {}
        # The reference's reset observation is sampled (forced) right after set_init_state: a
        # render now is of that instant.
        self.captured, self.capture_armed = {}, False
        self.expert = None
        self.demo = DemoBuffer() if demo else None
        if not perturbation:
            return {}
        applied = perturb.apply(self.env, perturbation)
        if self.resetter is not None:
            self.resetter.model_changed = True  # the next reset recompiles (in_place_reset.py)
        self.pending_textures = applied.textures
        self.obs = self._regenerate_obs()
        return applied.details

    def watch_goal(self) -> None:
        """Starts the episode's goal facts from the scene its reset left (after any perturbation).
        They are a by-product: a scene they cannot read (an unusual goal or object) gets none, and
        the episode runs as ever."""
        assert self.env is not None, "reset before watch_goal"
        try:
            self.watch = GoalWatch(self.env.env)
        except Exception as exc:  # noqa: BLE001 - any failure to observe must not cost the episode
            self.watch = None
            print(f"warning: no goal facts for {self.info.name}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)

    def _nearest_official(self, state: np.ndarray) -> dict:
        """The official init state nearest to `state` (largest absolute difference over every
        entry but the time), and that difference: 0 would mean the drawn scene is an official one."""
        official = np.asarray(self.init_states, dtype=np.float64)
        if official.ndim != 2 or official.shape[1] != state.shape[0]:
            return {"nearest_official": None, "nearest_index": None}
        gaps = np.abs(official[:, 1:] - state[None, 1:]).max(axis=1)
        k = int(np.argmin(gaps))
        return {"nearest_official": float(gaps[k]), "nearest_index": k}

    def _reach_scene(self, key: tuple[str, str, int], scene: str, trial: int, fresh: bool) -> None:
        """Leaves the env just reset for the (trial+1)-th time since it was built for `key` and
        seeded: the reference loop's scene for that trial. Reuses the env when it was built for the
        same key (scene or env group, text, seed) and is not past that count; `fresh` always builds
        anew (the rebuild schedule). A new env is built from the file `scene`."""
        _, _, seed = key
        self.rebuilt = False
        if self.adopted and not fresh and self.env_key == key:
            self._reseed_adopted(seed)
        if fresh or self.env is None or self.env_key != key or self.resets > trial:
            self._build(seed, scene)
            assert self.env is not None
            self.env.seed(seed)
            self.env_key, self.resets, self.adopted = key, 0, False
        assert self.env is not None
        assert self.resetter is not None
        while self.resets <= trial:
            self.resetter.reset()
            self.resets += 1

    def step(self, actions: np.ndarray, capture: bool = False) -> StepResult:
        """`capture`: the observation after the chunk will be rendered, so its last step takes the
        images at the observable sampling point. (A chunk cut short by success ends with a frame
        rendered after that step instead; no policy sees it.)"""
        assert self.env is not None, "reset before step"
        executed, done, reward = 0, False, 0.0
        self.captured = {}
        for i, action in enumerate(actions):
            if not np.all(np.isfinite(action)):
                raise ValueError(f"non-finite action at chunk index {executed}: {action.tolist()}")
            # A demonstration renders before each expert action, the first right after warm-up.
            self.capture_armed = (capture or self.demo is not None) and i == len(actions) - 1
            self.obs, r, done, _ = self.env.step(action.tolist())
            self.capture_armed = False
            if self.watch is not None:
                try:
                    self.watch.update()
                except Exception as exc:  # noqa: BLE001 - as in watch_goal
                    self.watch = None
                    print(f"warning: goal facts of {self.info.name} stopped: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            executed += 1
            reward += float(r)
            if done:
                break
        return StepResult(executed, bool(done), reward)

    def expert_step(self, max_actions: int, render: bool = False) -> tuple[np.ndarray, StepResult, str]:
        """Runs the expert for up to `max_actions` env steps. It is built on its first call, after
        the orchestrator's warm-up, so it plans from the settled scene."""
        assert self.env is not None, "reset before expert_step"
        if self.expert is None:
            self.expert = Expert(self.env.env)
        taken: list[np.ndarray] = []
        executed, done, reward = 0, False, 0.0
        for _ in range(max_actions):
            if self.demo is not None:
                images = {cam: self.render(cam) for cam in self.cameras}
                self.demo.observe(images, self.proprio(), self.sim_state())
            action = self.expert.act()
            if self.demo is not None:
                self.demo.act(action)
            taken.append(action)
            # A recorded episode renders after the last action (demonstrations after every one).
            result = self.step(action[None, :], capture=render and len(taken) == max_actions)
            executed += result.executed
            reward += result.reward
            if result.done:
                done = True
                break
        return np.asarray(taken, dtype=np.float64).reshape(-1, 7), StepResult(executed, done, reward), self.expert.phase

    def save_demo(self, path: str, key: str) -> int:
        """Writes the buffered episode (reset with demo=True) to a part file (demos.py)."""
        if self.demo is None or self.env is None or not self.demo.states:
            raise RuntimeError("save_demo needs an expert episode reset with demo=true")
        attrs = task_attrs(self.env.env, self.info.bddl_file, self.info.language, self.cameras, (self.height, self.width))
        # As in LIBERO's datasets, the demo starts at its first recorded state (here: after the
        # orchestrator's warm-up), and init_state is that state.
        return write_part(path, key, self.demo, self.demo.states[0], self.env.sim.model.get_xml(), attrs)

    def success(self) -> bool:
        assert self.env is not None
        return bool(self.env.check_success())

    def render(self, camera: str) -> np.ndarray:
        """The camera's image of the current observation: the one captured at the sampling point
        of the last step if there is one, else rendered now (after a reset: the reference's
        instant too). Never corrupted: sensor noise is applied to the policy's copy (`corrupt`)."""
        img = self.captured.get(camera)
        if img is None:
            img = self._render_raw(camera)
        return img

    def _render_raw(self, camera: str) -> np.ndarray:
        assert self.env is not None
        try:
            img = self.env.sim.render(camera_name=camera, width=self.width, height=self.height)
        except Exception as exc:
            raise explain_render_failure(exc) from exc
        if self.pending_textures:
            # Changed texture pixels reach the GPU only when uploaded into the render context,
            # which exists once something has been rendered.
            import mujoco

            ctx = self.env.sim._render_context_offscreen
            ctx.gl_ctx.make_current()
            for tid in self.pending_textures:
                mujoco.mjr_uploadTexture(self.env.sim.model._model, ctx.con, tid)
            self.pending_textures = {}
            img = self.env.sim.render(camera_name=camera, width=self.width, height=self.height)
        return np.ascontiguousarray(img, dtype=np.uint8)

    def proprio(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(self.obs[k], dtype=np.float64) for k in PROPRIO_KEYS if k in self.obs}

    def sim_state(self) -> np.ndarray:
        assert self.env is not None
        return np.asarray(self.env.get_sim_state(), dtype=np.float64)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
        self.resetter = None
        self.env_key, self.resets = None, 0


def render_backend() -> str:
    return os.environ.get("MUJOCO_GL", "")


def gl_info() -> dict[str, str]:
    """The OpenGL implementation MuJoCo's offscreen context gets under this backend (Mesa llvmpipe
    on a CPU machine, the NVIDIA driver on a GPU one): recorded in run.json, since frames may differ."""
    import mujoco
    from OpenGL import GL

    ctx = mujoco.GLContext(1, 1)
    try:
        ctx.make_current()
        names = {"vendor": GL.GL_VENDOR, "renderer": GL.GL_RENDERER, "version": GL.GL_VERSION}
        return {k: GL.glGetString(e).decode() for k, e in names.items()}
    finally:
        ctx.free()


_RENDER_PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libopengl0",
    "osmesa": "libosmesa6",
}


def explain_render_failure(exc: BaseException) -> BaseException:
    """Turns an OpenGL/EGL/OSMesa failure into an error that names the Debian packages to install."""
    text = f"{type(exc).__name__}: {exc}"
    if not any(word in text for word in ("EGL", "OSMesa", "osmesa", "OpenGL", "GLError", "libGL", "gladLoadGL")):
        return exc
    backend = render_backend() or "egl"
    other = "osmesa" if backend == "egl" else "egl"
    return RuntimeError(
        f"MuJoCo cannot render offscreen with MUJOCO_GL={backend} ({text}). "
        f"Install the Debian packages: apt-get install {_RENDER_PACKAGES.get(backend, _RENDER_PACKAGES['egl'])} "
        f"(or try --render-backend {other}); `fomo-eval doctor` checks this."
    )
