"""Writes tests/fixtures/peers/openvla/: golden bytes made by OpenVLA's and OpenVLA-OFT's own code
(their `experiments/robot/...` functions and `vla-scripts/deploy.py` servers), the reference for the
`openvla+http://` client (harness/policy/src/remote/openvla.rs, `golden_*` tests).

Two stages, each in the environment that has what it needs:

1. `renders` (the worker's .venv, which has LIBERO): one raw LIBERO observation, as OpenVLA's
   run_libero_eval.py reaches it (OffScreenRenderEnv at 256x256, env.seed(0), reset, init state 0 of
   libero_goal task 0, 10 no-op steps [0,0,0,0,0,0,-1]): the raw agentview and wrist renders
   (`agentview.rgb`, `wrist.rgb`: H x W x 3 bytes, as rendered, not yet rotated) and the proprio
   (`raw.json`, float64 bits as little-endian hex).
       PYTHONPATH=bridge_py MUJOCO_GL=egl .venv/bin/python tests/support/openvla_peer_fixture.py renders

2. `golden` (a scratch venv with OpenVLA's own TensorFlow pin and numpy; nothing of it is a project
   dependency), given checkouts of the two repositories (commits in tests/fixtures/peers/README.md):
       python3 -m venv /tmp/ovla && /tmp/ovla/bin/pip install tensorflow-cpu==2.15.0 numpy==1.26.4 \\
           pillow json-numpy fastapi uvicorn requests tqdm
       /tmp/ovla/bin/python tests/support/openvla_peer_fixture.py golden --openvla DIR --oft DIR
   The peers' modules import torch, transformers, prismatic, draccus and LIBERO at import time for
   code this stage never runs (model loading); those names are stand-in modules here (`stub_heavy`),
   and the model and processor are stand-ins that record what they are given and answer a fixed
   action. Everything that touches an image, a prompt, a state or an action is the peers' own code,
   called as their LIBERO evaluation calls it:
   - OpenVLA (openvla/openvla): `get_libero_image(obs, 224)` (180° rotation, JPEG round trip,
     lanczos3), then `get_vla_action(..., center_crop=True)` (crop to 90 % of the area, resize back);
     the image and prompt the processor receives are what a deploy.py server must receive, so
     `request_openvla.json` is the body `{"image", "instruction", "unnorm_key"}` with that image
     (json_numpy), and deploy.py's own `OpenVLAServer.predict_action` is run on it: it must give its
     processor the same prompt and pixels; its JSONResponse is `reply_openvla.json` (and, for the
     same body double-encoded as `{"encoded": text}`, `reply_openvla_encoded.json`); the env action
     is `normalize_gripper_action(binarize=True)` then `invert_gripper_action`.
   - OpenVLA-OFT (moojink/openvla-oft): `prepare_observation(obs, 224)` (rotation, then
     `resize_image_for_policy` for both cameras, the 8-d state), plus `instruction`: the body the
     client posts (`request_oft.json`); OFT's deploy.py `OpenVLAServer.get_server_action` is run on
     it (its `get_vla_action` crops server-side and normalizes the proprio); its answer, a chunk of 8,
     is `reply_oft.json`; the env actions are `process_action(a, "openvla")` of each.
   `expected.json` keeps the instruction, the keys, the server-side prompts, SHA-256 of the pixels
   each server's processor saw, and the env actions as float64 bits.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.machinery
import json
import os
import sys
import types

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(os.path.dirname(os.path.dirname(HERE)), "tests", "fixtures", "peers", "openvla")
INSTRUCTION = "Open the middle drawer of the cabinet"  # capitalised: the prompt lowers it
UNNORM_KEY = "libero_goal"
# Gripper values on both sides of 0.5 and at it, so binarization and the sign flip show.
OPENVLA_ACTION = [0.012, -0.25, 0.5, 0.031, -0.002, 0.1, 0.62]
OFT_CHUNK = [[0.01 * k, -0.02 * k, 0.03, 0.001 * k, -0.004, 0.002, g]
             for k, g in enumerate([1.0, 0.0, 0.5, 0.50000001, 0.49999999, 0.9, 0.1, 1.0])]
PROPRIO = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]


def hex64(values) -> str:
    import numpy as np

    return np.asarray(values, dtype="<f8").tobytes().hex()


def renders() -> None:
    import tempfile

    import numpy as np

    os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))
    # The worker's task loader finds the files (LIBERO's `benchmark` module imports torch); the env
    # and its calls are LIBERO's own.
    from fomo_bridge.libero_env import LiberoTask

    task = LiberoTask("libero_goal", 0, ["agentview"], 256, 256, horizon=600, benchmark="libero")
    bddl, init_states, language = task.info.bddl_file, task.init_states, task.info.language
    task.close()
    from libero.libero.envs import OffScreenRenderEnv

    env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=256, camera_widths=256)
    env.seed(0)
    env.reset()
    obs = env.set_init_state(init_states[0])
    for _ in range(10):
        obs, _, _, _ = env.step([0, 0, 0, 0, 0, 0, -1])
    os.makedirs(OUT, exist_ok=True)
    for cam, file in (("agentview_image", "agentview.rgb"), ("robot0_eye_in_hand_image", "wrist.rgb")):
        img = np.ascontiguousarray(obs[cam], dtype=np.uint8)
        assert img.shape == (256, 256, 3), img.shape
        with open(os.path.join(OUT, file), "wb") as f:
            f.write(img.tobytes())
    raw = {"task": language, "size": [256, 256], "proprio_f64le": {k: hex64(obs[k]) for k in PROPRIO}}
    with open(os.path.join(OUT, "raw.json"), "w") as f:
        json.dump(raw, f, indent=2)
    env.close()
    print("wrote", OUT, language)


class _Stub(types.ModuleType):
    """A module whose every attribute is another stand-in (enough for import-time use)."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        return _Anything()


class _Anything:
    def __call__(self, *a, **k):
        return _Anything()

    def __getattr__(self, name: str):
        return _Anything()

    def __bool__(self) -> bool:
        return False

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> bool:
        return False

    def __mro_entries__(self, bases):
        return (object,)


class _StubFinder:
    """Answers imports of the heavy packages with stand-in modules."""

    HEAVY = ("torch", "transformers", "prismatic", "draccus", "libero", "imageio", "huggingface_hub", "peft", "timm", "wandb")

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.HEAVY:
            return importlib.machinery.ModuleSpec(name, self, is_package=True)
        return None

    def create_module(self, spec):
        m = _Stub(spec.name)
        m.__path__ = []
        return m

    def exec_module(self, module) -> None:
        pass


def stub_heavy() -> None:
    sys.meta_path.insert(0, _StubFinder())


class Recorder:
    """The processor and model stand-ins: record prompts and images, answer a fixed action."""

    def __init__(self, action) -> None:
        self.action = action
        self.seen: list[tuple[str, bytes, tuple]] = []

    def processor(self, prompt, image):
        import numpy as np

        arr = np.asarray(image, dtype=np.uint8)
        self.seen.append((prompt, arr.tobytes(), arr.shape))
        return _Inputs(pixel_values=None)

    def predict_action(self, **kwargs):
        import numpy as np

        self.kwargs = {k: v for k, v in kwargs.items() if k in ("unnorm_key", "do_sample", "proprio")}
        return np.array(self.action, dtype=np.float64)


class _Inputs(dict):
    def to(self, *a, **k):
        return self


def load_module(root: str, relpath: str, name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, os.path.join(root, relpath))
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def with_repo(root: str):
    """Imports `experiments.*` of one checkout (the two repositories share the package names)."""
    for name in [m for m in sys.modules if m == "experiments" or m.startswith("experiments.")]:
        del sys.modules[name]
    while root in sys.path:
        sys.path.remove(root)
    sys.path.insert(0, root)


def raw_obs():
    import numpy as np

    raw = json.load(open(os.path.join(OUT, "raw.json")))
    h, w = raw["size"]
    obs = {}
    for cam, file in (("agentview_image", "agentview.rgb"), ("robot0_eye_in_hand_image", "wrist.rgb")):
        obs[cam] = np.frombuffer(open(os.path.join(OUT, file), "rb").read(), dtype=np.uint8).reshape(h, w, 3).copy()
    for k, v in raw["proprio_f64le"].items():
        obs[k] = np.frombuffer(bytes.fromhex(v), dtype="<f8").copy()
    return obs


def sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def openvla(root: str, expected: dict) -> None:
    import json_numpy
    import numpy as np

    with_repo(root)
    from experiments.robot.libero.libero_utils import get_libero_image
    from experiments.robot.openvla_utils import get_vla_action
    from experiments.robot.robot_utils import invert_gripper_action, normalize_gripper_action

    obs = raw_obs()
    img = get_libero_image(obs, 224)
    rec = Recorder(OPENVLA_ACTION)
    action = get_vla_action(rec, rec.processor, "openvla/openvla-7b", {"full_image": img}, INSTRUCTION, UNNORM_KEY, center_crop=True)
    prompt, pixels, shape = rec.seen[0]
    assert shape == (224, 224, 3), shape
    sent = np.frombuffer(pixels, dtype=np.uint8).reshape(shape)
    body = {"image": sent, "instruction": INSTRUCTION, "unnorm_key": UNNORM_KEY}
    with open(os.path.join(OUT, "request_openvla.json"), "w") as f:
        f.write(json_numpy.dumps(body))

    # deploy.py's own handler on that body, as FastAPI hands it over (JSON parsed with json_numpy's hook).
    deploy = load_module(root, "vla-scripts/deploy.py", "openvla_deploy")
    server = deploy.OpenVLAServer.__new__(deploy.OpenVLAServer)
    server_rec = Recorder(OPENVLA_ACTION)
    server.openvla_path, server.device, server.processor, server.vla = "openvla/openvla-7b", "cpu", server_rec.processor, server_rec
    response = server.predict_action(json_numpy.loads(open(os.path.join(OUT, "request_openvla.json")).read()))
    server_prompt, server_pixels, _ = server_rec.seen[0]
    assert server_prompt == prompt, (server_prompt, prompt)
    assert server_pixels == pixels, "deploy.py's processor saw other pixels than get_vla_action's"
    assert server_rec.kwargs["unnorm_key"] == UNNORM_KEY
    with open(os.path.join(OUT, "reply_openvla.json"), "wb") as f:
        f.write(response.body)
    # The double-encoded variant (for clients without json_numpy): the answer is a JSON string
    # holding the json_numpy text.
    encoded = server.predict_action({"encoded": open(os.path.join(OUT, "request_openvla.json")).read()})
    assert server_rec.seen[1][1] == pixels
    with open(os.path.join(OUT, "reply_openvla_encoded.json"), "wb") as f:
        f.write(encoded.body)

    env_action = invert_gripper_action(normalize_gripper_action(np.array(action, dtype=np.float64), binarize=True))
    expected["openvla"] = {
        "peer_prompt": prompt,
        "sent_image_sha256": sha(pixels),
        "env_actions_f64le": [hex64(env_action)],
    }


def oft_constants(root: str) -> None:
    """OFT's platform constants (chunk 8, proprio 8, q01/q99 bounds for LIBERO) are plain Python:
    its own file, not a stand-in; the enum its utilities compare against is the same one."""
    constants = load_module(root, "prismatic/vla/constants.py", "prismatic.vla.constants")
    data_utils = types.ModuleType("prismatic.vla.datasets.rlds.utils.data_utils")
    data_utils.NormalizationType = constants.NormalizationType
    sys.modules[data_utils.__name__] = data_utils


def oft(root: str, expected: dict) -> None:
    import json_numpy
    import numpy as np

    with_repo(root)
    oft_constants(root)
    from experiments.robot.libero import run_libero_eval as loop
    from experiments.robot import openvla_utils

    obs = raw_obs()
    observation, _ = loop.prepare_observation(obs, 224)
    body = dict(observation)
    body["instruction"] = INSTRUCTION
    with open(os.path.join(OUT, "request_oft.json"), "w") as f:
        f.write(json_numpy.dumps(body))

    deploy = load_module(root, "vla-scripts/deploy.py", "oft_deploy")
    server = deploy.OpenVLAServer.__new__(deploy.OpenVLAServer)
    rec = Recorder(OFT_CHUNK)
    stats = {UNNORM_KEY: {"proprio": {"q01": [-0.5] * 8, "q99": [0.5] * 8, "min": [-1.0] * 8, "max": [1.0] * 8,
                                      "mean": [0.0] * 8, "std": [1.0] * 8, "mask": [True] * 7 + [False]}}}
    rec.norm_stats = stats
    rec.predict_action = lambda **kw: (rec.kwargs.update(kw) or (np.array(OFT_CHUNK, dtype=np.float64), None))
    rec.kwargs = {}
    server.cfg = types.SimpleNamespace(num_images_in_input=2, use_proprio=True, center_crop=True, unnorm_key=UNNORM_KEY, use_film=False)
    server.vla, server.processor, server.action_head, server.proprio_projector = rec, rec.processor, None, None
    # The server's get_vla_action is OFT's own (openvla_utils), crops included.
    deploy.get_vla_action = openvla_utils.get_vla_action
    response = server.get_server_action(json_numpy.loads(open(os.path.join(OUT, "request_oft.json")).read()))
    assert response != "error", "OFT's deploy.py refused the body (its log says why)"
    with open(os.path.join(OUT, "reply_oft.json"), "wb") as f:
        f.write(response.body)
    chunk = json_numpy.loads(response.body.decode())
    env_actions = [loop.process_action(np.array(a, dtype=np.float64), "openvla") for a in chunk]
    expected["oft"] = {
        "peer_prompts": [p for p, _, _ in rec.seen],
        "server_images_sha256": [sha(px) for _, px, _ in rec.seen],
        "state_f64le": hex64(observation["state"]),
        "env_actions_f64le": [hex64(a) for a in env_actions],
    }


def golden(args) -> None:
    stub_heavy()
    expected = {"instruction": INSTRUCTION, "unnorm_key": UNNORM_KEY}
    openvla(args.openvla, expected)
    oft(args.oft, expected)
    import numpy
    import tensorflow

    expected["environment"] = {"tensorflow": tensorflow.__version__, "numpy": numpy.__version__,
                               "python": sys.version.split()[0]}
    with open(os.path.join(OUT, "expected.json"), "w") as f:
        json.dump(expected, f, indent=2)
    print("wrote", OUT)


class LoggingRecorder(Recorder):
    """A stand-in that also writes one line per model call: what a server handed its model."""

    def __init__(self, action, log: str, fail_on: int = 0) -> None:
        super().__init__(action)
        self.log, self.fail_on, self.calls = log, fail_on, 0

    def predict_action(self, **kwargs):
        self.calls += 1
        if self.calls == self.fail_on:
            self.seen = []
            raise RuntimeError(f"stand-in model fails on call {self.calls}")
        out = super().predict_action(**kwargs)
        line = {"prompts": [p for p, _, _ in self.seen], "images_sha256": [sha(px) for _, px, _ in self.seen],
                "shapes": [list(s) for _, _, s in self.seen], "unnorm_key": kwargs.get("unnorm_key")}
        self.seen = []
        with open(self.log, "a") as f:
            f.write(json.dumps(line) + "\n")
        return out


def serve(args) -> None:
    """deploy.py's own server (FastAPI app, uvicorn, json_numpy) around a stand-in model, for an
    end-to-end run of `fomo-eval run --policy openvla+http://127.0.0.1:PORT` against it."""
    stub_heavy()
    import numpy as np

    with_repo(args.repo)
    if args.peer == "oft":
        oft_constants(args.repo)
    deploy = load_module(args.repo, "vla-scripts/deploy.py", "deploy")
    server = deploy.OpenVLAServer.__new__(deploy.OpenVLAServer)
    if args.peer == "openvla":
        rec = LoggingRecorder(OPENVLA_ACTION, args.log, args.fail_on)
        server.openvla_path, server.device, server.processor, server.vla = "openvla/openvla-7b", "cpu", rec.processor, rec
    else:
        from experiments.robot import openvla_utils

        rec = LoggingRecorder(OFT_CHUNK, args.log, args.fail_on)
        chunk = np.array(OFT_CHUNK, dtype=np.float64)
        plain = rec.predict_action
        rec.predict_action = lambda **kw: (plain(**kw), (chunk, None))[1]
        rec.norm_stats = {UNNORM_KEY: {"proprio": {"q01": [-0.5] * 8, "q99": [0.5] * 8, "mask": [True] * 7 + [False]}}}
        server.cfg = types.SimpleNamespace(num_images_in_input=2, use_proprio=True, center_crop=True, unnorm_key=UNNORM_KEY, use_film=False)
        server.vla, server.processor, server.action_head, server.proprio_projector = rec, rec.processor, None, None
        deploy.get_vla_action = openvla_utils.get_vla_action
    server.run("127.0.0.1", port=args.port)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="stage", required=True)
    sub.add_parser("renders")
    g = sub.add_parser("golden")
    g.add_argument("--openvla", required=True, help="a checkout of openvla/openvla")
    g.add_argument("--oft", required=True, help="a checkout of moojink/openvla-oft")
    v = sub.add_parser("serve")
    v.add_argument("--peer", choices=["openvla", "oft"], required=True)
    v.add_argument("--repo", required=True, help="that peer's checkout")
    v.add_argument("--port", type=int, required=True)
    v.add_argument("--log", required=True, help="one JSON line per model call")
    v.add_argument("--fail-on", type=int, default=0, help="the model raises on this call (1-based; deploy.py answers \"error\")")
    args = p.parse_args()
    {"renders": renders, "golden": golden, "serve": serve}[args.stage](*([] if args.stage == "renders" else [args]))


if __name__ == "__main__":
    main()
