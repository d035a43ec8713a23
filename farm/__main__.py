"""Command line of the farm: ``python -m farm bake|scene ...``.

``bake`` and ``scene`` run Blender through the bpy module; they import it only when called, so
the server process never imports bpy.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from addon.core.settings import DEVICE_CHOICES
from addon.core.tolerances import LIGHT_CHANGE_TOLERANCE

from .tasks import MAX_QUEUED_PER_CLIENT

USAGE = """usage: python -m farm COMMAND ...

commands:
  bake SCENE.blend --out DIR [options]   bake GI maps into a store (see: bake --help)
  scene {demo,cornell,courtyard,two_rooms} OUT.blend  build and save a generated scene
  publish STORE OUT [--lights FILE] [--levels L] [--farm URL] [--prune]
                                          write a folder any static host serves (viewer,
                                          scene, maps; see: publish --help)
  serve --store DIR [--blend SCENE.blend] [--host H] [--port P] [--workers N]
        [--backend local|ray] [--token T] ...
                                          start the farm (API, render workers, viewer;
                                          see: serve --help)
"""


def scene_main(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m farm scene")
    p.add_argument("name", choices=("demo", "cornell", "courtyard", "two_rooms"))
    p.add_argument("out", help="where to save the .blend")
    args = p.parse_args(argv)
    from addon.blender import cli, scenes
    with cli.quiet_stdout():
        path = scenes.build_and_save(args.name, args.out)
    print(f"saved {args.name} scene to {path}", file=sys.stderr)
    return 0


def serve_parser() -> argparse.ArgumentParser:
    """The options of ``python -m farm serve`` (the README's defaults are tested against it)."""
    p = argparse.ArgumentParser(prog="python -m farm serve",
                                description="Serve a store: HTTP API, render workers, viewer.")
    p.add_argument("--store", required=True, help="store folder made by `bake`")
    p.add_argument("--blend", help="scene to render missing nodes from (default: the baked one)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--workers", type=int, default=1, help="render worker processes (0: none)")
    p.add_argument("--heat-capacity", type=int, default=None,
                   help="heat table size (default 1/5 of the leaf count)")
    p.add_argument("--task-timeout", type=float, default=300.0, help="seconds per render task")
    p.add_argument("--max-renders", type=int, default=50, help="renders before a worker recycles")
    p.add_argument("--memory-limit-mb", type=float, default=4096.0,
                   help="resident memory past which a worker recycles")
    p.add_argument("--heat-flush-seconds", type=float, default=10.0,
                   help="how often heat is written back to the store")
    p.add_argument("--split-tolerance", type=float, default=None,
                   help="render a missing node on demand only where its ancestor's warped cube "
                        "misses its probe by more than this (default: the store's, set by an "
                        "--adaptive bake; 0 renders every node asked for)")
    p.add_argument("--light-change-tolerance", type=float, default=LIGHT_CHANGE_TOLERANCE,
                   help="after a light change, re-render a node only where its probes differ "
                        f"by more than this (default {LIGHT_CHANGE_TOLERANCE}; 0 re-renders all)")
    p.add_argument("--no-progressive", dest="progressive", action="store_false",
                   help="deliver on-demand renders at full quality only (no fast preview first)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where renders run: spawned processes on this machine (default), or "
                        "Ray actors on every machine of a Ray cluster")
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster to join: auto or HOST:PORT (default: start Ray here)")
    p.add_argument("--gpus-per-worker", type=float, default=0.0,
                   help="GPUs Ray gives each worker (Cycles renders on it; default 0: CPU)")
    p.add_argument("--device", default="auto", choices=DEVICE_CHOICES,
                   help="Cycles device of the render workers: auto (the best GPU a worker may "
                        "see, else the CPU; with Ray, a worker sees a GPU only with "
                        "--gpus-per-worker), cpu, or one GPU backend")
    p.add_argument("--token", default=None,
                   help="the operator's token for changing lights (default: $GIMAP_FARM_TOKEN;"
                        " generated and printed when binding beyond loopback)")
    p.add_argument("--allowed-hosts", default=None,
                   help="comma-separated Host names to answer (default: the bind address and "
                        "localhost; *.example.com wildcards allowed)")
    p.add_argument("--allowed-origins", default="",
                   help="comma-separated origins (https://site.example) whose pages may call "
                        "the API and the WebSocket (default: only the farm's own)")
    p.add_argument("--locate-rate", type=float, default=50.0,
                   help="locate requests per second per client, bursts of 4x (0: no limit)")
    p.add_argument("--write-rate", type=float, default=5.0,
                   help="writes per second per client, bursts of 4x (0: no limit)")
    p.add_argument("--header-timeout", type=float, default=10.0,
                   help="seconds a client has to send a request's headers")
    p.add_argument("--body-timeout", type=float, default=30.0,
                   help="seconds a client has to send a request's body")
    p.add_argument("--idle-timeout", type=float, default=5.0,
                   help="seconds an idle keep-alive connection stays open")
    p.add_argument("--max-light-states", type=int, default=32,
                   help="light states kept with their maps; the least recently used beyond "
                        "this are deleted (never the current or the baked one)")
    p.add_argument("--max-queued-per-client", type=int, default=MAX_QUEUED_PER_CLIENT,
                   metavar="N", help="renders one client address may have queued (default "
                   f"{MAX_QUEUED_PER_CLIENT}; behind a proxy every visitor has its address: "
                   "raise it there)")
    p.add_argument("--threads-per-worker", type=int, default=None, metavar="N",
                   help="Cycles threads of each render worker (default: this machine's cores "
                        "shared among --workers; with Ray 1, and each actor reserves as many "
                        "CPUs of the node it lands on)")
    p.add_argument("--viewer", default=None, metavar="DIR",
                   help="the viewer build to serve at / (default: viewer/dist; the tests serve "
                        "viewer/dist-test, the build with their pages and hooks)")
    p.add_argument("--log-level", default="info",
                   choices=("debug", "info", "warning", "error"),
                   help="farm log level (one line per render at info)")
    return p


def serve_main(argv) -> int:
    p = serve_parser()
    args = p.parse_args(argv)
    if args.backend != "ray" and (args.ray_address or args.gpus_per_worker):
        p.error("--ray-address and --gpus-per-worker need --backend ray")
    if not 0 <= args.gpus_per_worker <= 64:
        p.error("--gpus-per-worker must be 0..64")
    for name in ("locate_rate", "write_rate"):
        if not 0 <= getattr(args, name) <= 1e6:
            p.error(f"--{name.replace('_', '-')} must be 0..1000000")
    for name in ("header_timeout", "body_timeout", "idle_timeout"):
        if not 0 < getattr(args, name) <= 3600:
            p.error(f"--{name.replace('_', '-')} must be above 0 and at most 3600")
    if not 2 <= args.max_light_states <= 100000:
        p.error("--max-light-states must be 2..100000")
    for name in ("split_tolerance", "light_change_tolerance"):
        value = getattr(args, name)
        if value is not None and not 0 <= value < 100:
            p.error(f"--{name.replace('_', '-')} must be 0 up to below 100")
    if not 0 <= args.workers <= 64:
        p.error("--workers must be 0..64")
    if not 1 <= args.max_queued_per_client <= 100000:
        p.error("--max-queued-per-client must be 1..100000")
    if args.threads_per_worker is not None and not 1 <= args.threads_per_worker <= 1024:
        p.error("--threads-per-worker must be 1..1024")
    # Local workers share this machine's cores; a Ray actor lands on a machine of the
    # cluster's choosing, so by default it takes one core there (and reserves it).
    threads = args.threads_per_worker or (
        1 if args.backend == "ray" else max(1, (os.cpu_count() or 1) // max(args.workers, 1)))
    if not 0 < args.port < 65536:
        p.error("--port must be 1..65535")
    if args.viewer is not None and not (Path(args.viewer) / "index.html").is_file():
        p.error(f"--viewer {args.viewer}: no index.html there (cd viewer && npm run build)")
    import logging
    import uvicorn
    from addon.core.store import StoreError
    from .app import asgi_app
    from .service import Farm
    from .backends import blender_refusal
    from . import security
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        farm = Farm(args.store, blend=args.blend, workers=args.workers,
                    heat_capacity=args.heat_capacity, task_timeout=args.task_timeout,
                    max_renders=args.max_renders, memory_limit_mb=args.memory_limit_mb,
                    heat_flush_seconds=args.heat_flush_seconds,
                    split_tolerance=args.split_tolerance,
                    light_change_tolerance=args.light_change_tolerance,
                    progressive=args.progressive, backend=args.backend,
                    ray_address=args.ray_address, gpus_per_worker=args.gpus_per_worker,
                    max_light_states=args.max_light_states, device=args.device,
                    threads_per_worker=threads,
                    max_queued_per_client=args.max_queued_per_client)
    except StoreError as err:
        print(f"python -m farm serve: error: {err}", file=sys.stderr)
        return 2
    if args.blend and farm.blend is None:
        print(f"python -m farm serve: error: scene file {args.blend} does not exist",
              file=sys.stderr)
        return 2
    if farm.rendering:
        # One line and exit 2, never workers that fail to open the file, again and again.
        why = blender_refusal(farm.blend)
        if why:
            print(f"python -m farm serve: error: NOT RENDERING: {why}", file=sys.stderr)
            return 2
    try:
        farm.connect()
    except Exception as err:  # Ray's errors are many kinds; each is one line here
        print(f"python -m farm serve: error: cannot start the {args.backend} render backend: "
              f"{str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__}",
              file=sys.stderr)
        farm.stop()
        return 2
    if farm.not_rendering:
        print(f"python -m farm serve: warning: NOT RENDERING: {farm.not_rendering}; missing "
              "nodes and light changes get no new maps, only what is baked is served",
              file=sys.stderr)
    rendering = (f"{args.workers} {args.backend} render worker(s) of {threads} Cycles "
                 f"thread(s) on {farm.blend}") if farm.rendering else "no render workers"
    print(f"GI Map Tree farm: store {Path(args.store).resolve()}, {rendering}\n"
          f"viewer: http://{args.host}:{args.port}/  API: http://{args.host}:{args.port}"
          f"/api/v1/docs", file=sys.stderr, flush=True)
    token = args.token or os.environ.get(security.TOKEN_ENV) or None
    if token is None and not security.is_loopback(args.host):
        token = security.new_token()
        print(f"operator token (changing lights needs it; set --token or "
              f"{security.TOKEN_ENV} to choose one): {token}", file=sys.stderr, flush=True)
    hosts = [h.strip() for h in args.allowed_hosts.split(",")] if args.allowed_hosts else \
        security.default_hosts(args.host)
    origins = [o.strip().rstrip("/") for o in args.allowed_origins.split(",") if o.strip()]
    policy = security.Policy(token, hosts, origins,
                             security.RateLimit(args.locate_rate, 4 * args.locate_rate),
                             security.RateLimit(args.write_rate, 4 * args.write_rate))
    protocol = type("GuardedHttpTools", (security.GuardedHttpTools,),
                    {"header_timeout": args.header_timeout, "body_timeout": args.body_timeout})
    viewer = Path(args.viewer) if args.viewer else None
    uvicorn.run(asgi_app(farm, policy, viewer=viewer), host=args.host, port=args.port, log_level="warning",
                access_log=False, timeout_graceful_shutdown=3, http=protocol,
                timeout_keep_alive=args.idle_timeout)
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, end="")
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command in ("bake", "scene"):
        # Before bpy is imported: Blender's own temporary folder goes into a private one that
        # leaves with this process (and is cleaned at the next start if the process is killed).
        from addon.core import tempdirs
        with tempdirs.private_tmpdir(command):
            if command == "scene":
                return scene_main(rest)
            from addon.blender import cli
            return cli.run(rest)
    if command == "serve":
        return serve_main(rest)
    if command == "publish":
        from . import publish
        return publish.main(rest)
    print(f"python -m farm: unknown command {command!r}\n{USAGE}", file=sys.stderr, end="")
    return 2


if __name__ == "__main__":
    code = main()
    if "bpy" in sys.modules:  # bake and scene: the bpy module's exit can crash (see there)
        from addon.blender.compat import exit_process
        exit_process(code)
    sys.exit(code)
