"""A policy server that speaks GR00T's protocol (Isaac-GR00T gr00t/policy/server_client.py): ZeroMQ
REP, msgpack requests {"endpoint", "data", "api_token"?}, endpoints ping / kill / get_action / reset /
get_modality_config, errors as {"error": str}.

Two serializer generations, as GR00T's own MsgSerializer had them:
- current (default): the PyPI msgpack-numpy package's array maps (mnp.packb / mnp.unpackb), the
  modality config as {"__ModalityConfig__": True, "as_json": {...}};
- --wire npy (older): {"__ndarray_class__": True, "as_npy": <np.save bytes>}, the modality config as
  {"__ModalityConfig_class__": True, "as_json": {...}}.

Its modality config is GR00T's "libero_sim" one, served as the bytes GR00T's own serializer wrote
(tests/fixtures/peers/gr00t/modality_config*.msgpack). Every get_action is checked with the rules of
Gr00tSimPolicyWrapper.check_observation and Gr00tPolicy.check_observation (strict mode, as
run_gr00t_server.py runs them), derived from that config; the answer is {"action.<key>": float32
[B, 16, 1]} plus an empty info dict, as the wrapper returns it.
"""

from __future__ import annotations

import io
import os
import time

import msgpack
import msgpack_numpy as mnp
import numpy as np
import zmq

from common import Faults, announce, describe_array, fault_args, log_request, main_guard

PEERS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fixtures", "peers", "gr00t")


class CurrentWire:
    config_file = "modality_config.msgpack"
    marker = "__ModalityConfig__"

    @staticmethod
    def dumps(obj) -> bytes:
        return mnp.packb(obj, default=mnp.encode)

    @staticmethod
    def loads(data: bytes):
        return mnp.unpackb(data, object_hook=mnp.decode, raw=False)


class NpyWire:
    config_file = "modality_config_legacy.msgpack"
    marker = "__ModalityConfig_class__"

    @staticmethod
    def dumps(obj) -> bytes:
        def encode(o):
            if isinstance(o, np.ndarray):
                buf = io.BytesIO()
                np.save(buf, o, allow_pickle=False)
                return {"__ndarray_class__": True, "as_npy": buf.getvalue()}
            return o

        return msgpack.packb(obj, default=encode)

    @staticmethod
    def loads(data: bytes):
        def decode(o):
            if isinstance(o, dict) and "__ndarray_class__" in o:
                return np.load(io.BytesIO(o["as_npy"]), allow_pickle=False)
            return o

        return msgpack.unpackb(data, object_hook=decode)


def modality_config(wire, video_keys: str | None) -> tuple[bytes, dict]:
    """The served bytes and the config they hold ({modality: {"delta_indices", "modality_keys"}})."""
    raw = open(os.path.join(PEERS, wire.config_file), "rb").read()
    config = {k: v["as_json"] for k, v in msgpack.unpackb(raw, raw=False).items()}
    if video_keys:  # a checkpoint trained with other camera names
        config["video"]["modality_keys"] = video_keys.split(",")
        raw = msgpack.packb({k: {wire.marker: True, "as_json": v} for k, v in config.items()})
    return raw, config


def check_observation(obs: dict, config: dict) -> int:
    """Gr00tSimPolicyWrapper.check_observation on the flat keys, then Gr00tPolicy.check_observation's
    batch and language rules on the nested form it builds; returns the batch size."""
    sizes = []
    for modality, dtype, ndim in (("video", np.uint8, 5), ("state", np.float32, 3)):
        horizon = len(config[modality]["delta_indices"])
        for key in config[modality]["modality_keys"]:
            flat = f"{modality}.{key}"
            assert flat in obs, f"{modality.capitalize()} key '{flat}' must be in observation"
            v = obs[flat]
            assert isinstance(v, np.ndarray), f"{modality.capitalize()} key '{key}' must be a numpy array. Got {type(v)}"
            type_name = np.dtype(dtype).name
            assert v.dtype == dtype, f"{modality.capitalize()} key '{key}' must be a numpy array of type np.{type_name}. Got {v.dtype}"
            assert v.ndim == ndim, f"{modality.capitalize()} key '{key}' must be a numpy array with {ndim} dimensions, got {v.shape}"
            assert v.shape[1] == horizon, f"{modality.capitalize()} key '{key}'s horizon must be {horizon}. Got {v.shape[1]}"
            if modality == "video":
                assert v.shape[-1] == 3, f"Video key '{key}'s channel 'C' must be 3. Got {v.shape[-1]}"
            sizes.append(len(v))
    for key in config["language"]["modality_keys"]:
        assert key in obs, f"Language key '{key}' must be in observation"
        lang = obs[key]
        assert isinstance(lang, (tuple, list)), f"Language key '{key}' must be a tuple or list. Got {type(lang)}"
        assert all(isinstance(s, str) for s in lang), f"Language batch item must be a string. Got {[type(s) for s in lang]}"
        sizes.append(len(lang))
    assert len(set(sizes)) == 1, f"batch sizes differ across keys: {sizes}"
    return sizes[0]


def get_action(observation: dict, config: dict, mode: str, options=None):
    b = check_observation(observation, config)
    if mode == "fail":
        raise RuntimeError("injected policy failure")
    horizon = len(config["action"]["delta_indices"])
    action = {f"action.{k}": np.zeros((b, horizon, 1), dtype=np.float32) for k in config["action"]["modality_keys"]}
    action["action.gripper"][:] = 1.0  # open, in the model's [0, 1] convention
    action["action.z"][:] = 0.02
    if mode == "nan":
        action["action.y"][0, 1, 0] = np.nan
    if mode == "bad_shape":
        action["action.x"] = np.zeros((b, horizon + 1, 1), dtype=np.float32)
    return action, {}


def main(args) -> None:
    wire = NpyWire if args.wire == "npy" else CurrentWire
    config_bytes, config = modality_config(wire, args.video_keys)
    faults = Faults(args)
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REP)
    port = args.port or sock.bind_to_random_port("tcp://127.0.0.1")
    if args.port:
        sock.bind(f"tcp://127.0.0.1:{port}")
    announce(port)
    while True:
        request = wire.loads(sock.recv())
        try:
            endpoint = request.get("endpoint", "get_action")
            if endpoint == "get_modality_config":
                sock.send(config_bytes)
                continue
            if endpoint == "ping":
                result = {"status": "ok", "message": "Server is running"}
            elif endpoint == "kill":
                sock.send(wire.dumps({}))
                return
            elif endpoint == "reset":
                result = {}
            elif endpoint == "get_action":
                mode = faults.next()
                obs = request["data"]["observation"]
                log_request(args.log, {k: describe_array(v) if isinstance(v, np.ndarray) else v for k, v in obs.items()})
                if mode == "hang":
                    time.sleep(args.hang_seconds)
                result = get_action(config=config, mode=mode, **request["data"])
            else:
                raise ValueError(f"Unknown endpoint: {endpoint}")
            sock.send(wire.dumps(result))
        except Exception as e:
            sock.send(wire.dumps({"error": str(e)}))


if __name__ == "__main__":
    parser = fault_args(__doc__)
    parser.add_argument("--wire", choices=["msgpack_numpy", "npy"], default="msgpack_numpy")
    parser.add_argument("--video-keys", help="serve a modality config with these video keys (comma-separated)")
    main_guard(lambda: main(parser.parse_args()))
