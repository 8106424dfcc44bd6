"""Entry points: `python -m fomo_bridge worker ...`, `catalog SUITE`, `selfcheck`."""

from __future__ import annotations

import argparse
import json
import os
import sys


def _prepare_environment() -> None:
    # LIBERO writes a config.yaml on first import; keep it inside this environment, never in $HOME.
    os.environ.setdefault("LIBERO_CONFIG_PATH", os.path.join(sys.prefix, "fomo-config", "libero"))
    os.environ.setdefault("FOMO_LIBEROPLUS_CONFIG_PATH", os.path.join(sys.prefix, "fomo-config", "liberoplus"))
    os.environ.setdefault("FOMO_LIBEROPRO_CONFIG_PATH", os.path.join(sys.prefix, "fomo-config", "liberopro"))
    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fomo_bridge")
    sub = parser.add_subparsers(dest="command", required=True)
    w = sub.add_parser("worker", help="serve one orchestrator over ZeroMQ")
    w.add_argument("--endpoint", required=True)
    w.add_argument("--worker-id", required=True)
    w.add_argument("--parent-pid", type=int, default=0)
    c = sub.add_parser("catalog", help="print a suite's tasks as JSON")
    c.add_argument("suite")
    c.add_argument("--benchmark", choices=("libero", "liberoplus", "liberopro"), default="libero")
    sub.add_parser("selfcheck", help="import the simulator stack, render one frame, print versions as JSON")
    sub.add_parser("merge-demos", help="merge demonstration part files; reads a JSON spec on stdin")
    args = parser.parse_args(argv)
    _prepare_environment()

    if args.command == "worker":
        from .parent_watch import die_with_parent
        from .server import serve

        die_with_parent(args.parent_pid)
        return serve(args.endpoint, args.worker_id, args.parent_pid)
    if args.command == "merge-demos":
        return _merge_demos()
    if args.command == "catalog":
        if args.benchmark == "liberoplus":
            return _liberoplus_catalog(args.suite)
        return _liberopro_catalog(args.suite) if args.benchmark == "liberopro" else _catalog(args.suite)
    return _selfcheck()


def _merge_demos() -> int:
    """stdin: {"files": [{"out": PATH, "parts": [[PART_FILE, KEY], ...]}, ...]}; stdout: one result per file."""
    from .demos import merge

    spec = json.load(sys.stdin)
    results = [dict(out=f["out"], **merge(f["out"], [(p, k) for p, k in f["parts"]])) for f in spec["files"]]
    json.dump({"files": results}, sys.stdout)
    sys.stdout.write("\n")
    return 0


def _catalog(suite: str) -> int:
    from .init_states import load_init_states
    from .libero_tasks import suite_tasks

    tasks = []
    for t in suite_tasks(suite):
        tasks.append(
            {
                "index": t.index,
                "name": t.name,
                "instruction": t.language,
                "bddl_file": t.bddl_file,
                "n_init_states": int(len(load_init_states(t.init_states_file))),
            }
        )
    json.dump({"suite": suite, "tasks": tasks}, sys.stdout)
    sys.stdout.write("\n")
    return 0


def _liberoplus_catalog(suite: str) -> int:
    """The task map and facts about the suite's files; Rust reads the names (perturb/liberoplus.rs)."""
    from .liberoplus_tasks import catalogue

    os.environ["LIBERO_CONFIG_PATH"] = os.environ["FOMO_LIBEROPLUS_CONFIG_PATH"]
    reply = catalogue(suite)
    reply["classification"] = classification_file()
    json.dump(reply, sys.stdout)
    sys.stdout.write("\n")
    return 0


def _liberopro_catalog(suite: str) -> int:
    """Facts about the base suite's perturbed folders; Rust composes the instances (perturb/liberopro.rs)."""
    from .liberopro_tasks import catalogue

    os.environ["LIBERO_CONFIG_PATH"] = os.environ["FOMO_LIBEROPRO_CONFIG_PATH"]
    json.dump(catalogue(suite), sys.stdout)
    sys.stdout.write("\n")
    return 0


def classification_file() -> str | None:
    """Upstream's task_classification.json, where an installed LIBERO-Plus ships one (0.1.5 does not)."""
    from .liberoplus_tasks import liberoplus_root

    root = liberoplus_root()
    for candidate in (
        os.path.join(root, "benchmark", "task_classification.json"),
        os.path.join(root, "task_classification.json"),
        os.path.join(os.path.dirname(root), "task_classification.json"),
    ):
        if os.path.isfile(candidate):
            return candidate
    return None


def _selfcheck() -> int:
    """Used by `fomo-eval doctor`: each check reports ok/error separately so the fix can be named."""
    report: dict[str, object] = {"python": sys.version.split()[0], "mujoco_gl": os.environ.get("MUJOCO_GL")}
    try:
        from .server import versions

        report["versions"] = versions()
        import libero.libero.envs  # noqa: F401

        report["libero_import"] = "ok"
    except Exception as exc:
        report["libero_import"] = f"{type(exc).__name__}: {exc}"
    try:
        from .libero_tasks import libero_root

        assets = os.path.join(libero_root(), "assets")
        report["libero_assets"] = "ok" if os.path.isdir(os.path.join(assets, "scenes")) else f"missing: {assets}"
    except Exception as exc:
        report["libero_assets"] = f"{type(exc).__name__}: {exc}"
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><light pos='0 0 1'/><geom size='.1'/></worldbody></mujoco>")
        with mujoco.Renderer(model, 32, 32) as renderer:
            renderer.update_scene(mujoco.MjData(model))
            pixels = renderer.render()
        report["render"] = "ok" if pixels.shape == (32, 32, 3) else f"unexpected frame shape {pixels.shape}"
        from .libero_env import gl_info

        report["gl"] = gl_info()
    except Exception as exc:
        report["render"] = f"{type(exc).__name__}: {exc}"
    json.dump(report, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
