"""The worker against the protocol's JSON Schema (docs/protocol.schema.json, generated from the Rust
types in harness/worker/src/messages.rs): a real worker process on a real socket gets the requests
the orchestrator makes (the schema's `examples`, serialized by the Rust types) and every header it
sends back, `ready` included, must validate against the schema of a reply that request may get."""

import json
import os
import secrets
import subprocess
import sys
import tempfile

import jsonschema
import numpy as np
import zmq

from fomo_bridge.wire import Message, decode, encode

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCHEMA_PATH = os.path.join(ROOT, "docs", "protocol.schema.json")


def load_schema() -> dict:
    with open(SCHEMA_PATH) as f:
        return json.load(f)


def check(schema: dict, header: dict) -> None:
    jsonschema.validate(header, schema, format_checker=jsonschema.Draft202012Validator.FORMAT_CHECKER)


def test_the_schema_speaks_the_workers_protocol_version_and_its_examples_are_valid_requests():
    from fomo_bridge import PROTOCOL_VERSION

    schema = load_schema()
    assert schema["protocol"] == PROTOCOL_VERSION
    for example in schema["examples"]:
        check(schema["requests"][example["type"]], {**example, "id": 1, "blobs": []})
    # A malformed request is refused by the schema, as the orchestrator would never send it.
    bad = {**schema["examples"][1], "id": 1, "blobs": [], "task_index": "0"}
    try:
        check(schema["requests"]["load_task"], bad)
    except jsonschema.ValidationError:
        pass
    else:
        raise AssertionError("a string task_index validated")


def test_a_real_worker_accepts_the_orchestrators_requests_and_answers_with_valid_replies():
    schema = load_schema()
    ctx = zmq.Context()
    sock = ctx.socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    endpoint = f"ipc://{tempfile.mkdtemp(prefix='fomo-schema-')}/w0.sock"
    sock.bind(endpoint)
    secret = secrets.token_hex(16)
    env = {**os.environ, "PYTHONPATH": os.path.join(ROOT, "bridge_py")}
    worker = subprocess.Popen(
        [sys.executable, "-m", "fomo_bridge", "worker", "--endpoint", endpoint, "--worker-id", "w0", "--parent-pid", str(os.getpid())],
        env=env,
        stdin=subprocess.PIPE,
    )
    # As the orchestrator gives it: one line on stdin, then the pipe closes.
    assert worker.stdin is not None
    worker.stdin.write(f"{secret}\n".encode())
    worker.stdin.close()
    seen = []
    last_frames: list = [None]
    try:

        def receive() -> tuple[bytes, dict]:
            assert sock.poll(120_000), "the worker did not answer within 120 s"
            peer, *frames = sock.recv_multipart()
            last_frames[0] = frames
            msg = decode(frames)
            return peer, {**msg.header, "blobs": json.loads(frames[0])["blobs"]}

        peer, ready = receive()
        check(schema["replies"]["ready"], ready)
        assert ready["secret"] == secret
        image = (np.random.default_rng(0).random((32, 32, 3)) * 255).astype(np.uint8)
        for i, example in enumerate(schema["examples"]):
            blobs = {"step": {"actions": np.zeros((2, 7))}, "corrupt": {"image": image}}.get(example["type"], {})
            sock.send_multipart([peer, *encode(Message({**example, "id": i}, blobs))])
            _, reply = receive()
            if example["type"] == "corrupt":
                # upstream's function with numpy seeded as asked: the very bytes a direct call gives
                from fomo_bridge import sensor_noise

                got = decode(last_frames[0]).blobs["image"]
                want = sensor_noise.apply(example["noise"], image, example["seed"])
                assert got.shape == image.shape and np.array_equal(got, want) and not np.array_equal(got, image)
            kind = reply["type"]
            assert kind in schema["answers"][example["type"]], f"{example['type']} answered {kind}: {reply}"
            check(schema["replies"][kind], reply)
            assert reply["id"] == i
            seen.append((example["type"], kind))
        assert worker.wait(timeout=30) == 0
    finally:
        if worker.poll() is None:
            worker.kill()
        sock.close()
        ctx.term()
    # Every request got its ordinary answer (the expert may decline a task: an error reply is valid).
    assert [s for s in seen if s[0] != "expert_step"] == [
        ("hello", "hello"),
        ("load_task", "task_loaded"),
        ("reset", "observation"),
        ("step", "observation"),
        ("corrupt", "corrupted"),
        ("close", "closed"),
    ], seen
