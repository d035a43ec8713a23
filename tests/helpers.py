"""Helpers shared by the tests: test vectors, and the farm CLI as a subprocess (real bpy)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The viewer build the tests and benchmarks serve: its hooks (window.__gimap) and test pages.
TEST_VIEWER = ROOT / "viewer" / "dist-test"
VECTORS = ROOT / "tests" / "vectors"
ARTIFACTS = ROOT / "tests" / "artifacts"

#: Tiny bake settings used by the tests: depth 1, every node of levels 0..1, 16 px, 16 samples.
TINY_BAKE = ("--depth", "1", "--levels", "1", "--res", "16", "--samples", "16", "--no-denoise")


def load_vectors(name: str):
    return json.loads((VECTORS / f"{name}.json").read_text())


def run_farm(*args, timeout=600, check=False, env=None) -> subprocess.CompletedProcess:
    """Run ``python -m farm ARGS`` in a fresh interpreter (bpy breaks after a fork); ``env``
    adds to the environment."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    proc = subprocess.run([sys.executable, "-m", "farm", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"farm {args} exited {proc.returncode}:\n{proc.stderr[-4000:]}")
    return proc


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FarmServer:
    """``python -m farm serve`` on a free loopback port, as a subprocess (real server, workers)."""

    def __init__(self, store, *extra, workers=1, timeout=60, env=None, preexec_fn=None):
        self.store, self.extra, self.workers = store, [str(e) for e in extra], workers
        self.env = env or {}
        self.preexec_fn = preexec_fn  # run in the server's process before it starts (limits)
        self.timeout = timeout
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.proc = None

    def start(self, timeout=None):
        import httpx
        import time
        env = {**os.environ, "PYTHONPATH": str(ROOT), **self.env}
        self.log = open(Path(self.store) / f"serve_{self.port}.log", "a")
        # The test build of the viewer (its hooks and test pages), unless a test names one.
        viewer = [] if "--viewer" in self.extra else ["--viewer", str(TEST_VIEWER)]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "farm", "serve", "--store", str(self.store), "--port",
             str(self.port), "--workers", str(self.workers), *viewer, *self.extra], cwd=ROOT,
            env=env,
            stdout=self.log, stderr=subprocess.STDOUT, preexec_fn=self.preexec_fn)
        deadline = time.time() + (timeout or self.timeout)
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"farm exited with {self.proc.returncode}")
            try:
                if httpx.get(self.base + "/api/v1/scene", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.2)
        raise RuntimeError("farm did not answer in time")

    def worker_pids(self) -> list[int]:
        """PIDs of the render worker processes (children of the server)."""
        kids = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
                cmd = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == self.proc.pid and b"spawn_main" in cmd:
                kids.append(int(entry.name))
        return kids

    def stop(self, sig=None):
        import signal
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(sig or signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def metrics(server) -> dict[str, float]:
    """The farm's Prometheus metrics ``gimap_<name>``, by name (one GET /api/v1/stats of
    ``server.base``)."""
    import httpx
    text = httpx.get(f"{server.base}/api/v1/stats", timeout=10).text
    return {line.split()[0].removeprefix("gimap_"): float(line.split()[1])
            for line in text.splitlines() if line.startswith("gimap_")}


def metric(server, name) -> float:
    """The farm's Prometheus metric ``gimap_<name>``."""
    return metrics(server)[name]


def farm_idle(server) -> bool:
    """Nothing queued and no worker rendering (one read of the stats)."""
    m = metrics(server)
    return m["queue_depth"] == 0 and m["workers_busy"] == 0


def wait_for(events, predicate, timeout=120):
    """The first event on a farm's WebSocket ``events`` for which ``predicate`` holds."""
    import time
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            event = json.loads(events.recv(timeout=max(0.1, deadline - time.time())))
        except TimeoutError:
            break
        if predicate(event):
            return event
    raise AssertionError("the awaited event did not come")


def room_with_pillar():
    """A closed 8 x 6 x 4 m room (inward faces) and a solid pillar in front of the origin."""
    import trimesh
    room = trimesh.creation.box(extents=(8, 6, 4))
    room.invert()  # normals inward: we stand inside
    pillar = trimesh.creation.box(extents=(0.6, 0.6, 4.0))
    pillar.apply_translation((1.5, 0.0, 0.0))
    return trimesh.util.concatenate([room, pillar])


def textured_cube(mesh, centre, n, seed=0):
    """A reference cube with ray-cast depth and a GI that differs per texel (random)."""
    import numpy as np
    from addon.core import warp
    from support.geometry import cube_depth
    rng = np.random.default_rng(seed)
    gi = rng.uniform(0.1, 2.0, size=(6, n, n, 3)).astype(np.float32)
    return warp.RefCube(np.asarray(centre, float), gi, cube_depth(mesh, centre, n))


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"]


def store_maps(store, key: int, light: str, maps, settings, seconds: float = 0.1):
    """A node's maps into ``store`` as a render delivers them (Store.apply_result, the store's
    one writer of maps); the encoding's Sanitised report."""
    from addon.core import render_task as rt
    data, report = rt.encode_maps(maps)
    store.apply_result(rt.RenderResult(key, light, rt.BAKED, maps=data,
                                       settings_json=settings.to_json(), seconds=seconds))
    return report


def drain(queue) -> list:
    """Every task a TaskQueue holds, taken as a worker takes them: best first."""
    tasks = []
    while (task := queue.take(timeout=0)) is not None:
        tasks.append(task)
    return tasks
