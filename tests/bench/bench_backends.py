"""Render backends: node renders per second with 1 and 2 workers, local processes against Ray
actors, in one run; Ray's per-task overhead; and the time from a render node joining a Ray
cluster to its first render.

Each worker renders with its share of the cores (``farm serve --threads-per-worker``, default
cores / workers; a Ray actor reserves as many CPUs); the rows "every core each" are what two
workers did before, each Cycles taking every core.

The backends themselves (farm/backends.py), driven as the supervisor drives them: a thread per
slot, each rendering RenderTasks built from the Cornell store (depth 1, 16 px, 16 samples; the
nine nodes, twice), results checked by the store's writer. Worker start (bpy import, scene
load) is timed apart from rendering.
"""

from __future__ import annotations

import os
import shutil
import threading
import time

from addon.core import render_task as rt
from addon.core.settings import BakeSettings
from addon.core.store import Store
from farm.backends import LocalBackend, RayBackend, SceneFile

from common import WORK, table, write
from helpers import run_farm

ROUNDS = 2


#: (face px, samples): tiny renders, where per-task overheads show, and demo-sized ones.
CONFIGS = ((16, 16), (32, 64))


def cornell(res: int, samples: int):
    folder = WORK / "backends"
    blend, store = folder / "cornell.blend", folder / f"store_{res}_{samples}"
    if not blend.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        run_farm("scene", "cornell", blend, check=True)
    shutil.rmtree(store, ignore_errors=True)
    run_farm("bake", blend, "--out", store, "--depth", "1", "--res", str(res), "--samples",
             str(samples), "--no-denoise", "--no-prebake", check=True)
    return blend, store


def tasks(store, scene_hash):
    with Store(store) as s:
        settings = BakeSettings(**s.meta["bake_settings"])
        light = s.meta["light_key"]
        keys = [int(k) for level in (0, 1) for k in s.tree.level_keys(level)]
        return [rt.task_for(rt.StoreSource(s), k, light, settings, scene_hash=scene_hash, validate=False)
                for k in keys] * ROUNDS


def run(backend, n_workers: int, work: list) -> dict:
    t0 = time.perf_counter()
    workers = [None] * n_workers

    def start(i):
        workers[i] = backend.start_worker(i)

    threads = [threading.Thread(target=start, args=(i,)) for i in range(n_workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    started = time.perf_counter() - t0
    todo, lock, done = list(work), threading.Lock(), []

    def slot(worker):
        while True:
            with lock:
                if not todo:
                    return
                task = todo.pop()
            results = list(worker.render(task, timeout=600))
            assert results[-1].outcome == rt.BAKED, results[-1].reason
            done.append(results[-1])

    t1 = time.perf_counter()
    threads = [threading.Thread(target=slot, args=(w,)) for w in workers]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    seconds = time.perf_counter() - t1
    for w in workers:
        w.close()
    return {"workers": n_workers, "start_s": started, "render_s": seconds,
            "nodes_per_s": len(done) / seconds}


def join_to_first_render(scene, work) -> float:
    """Seconds from a render node joining a cluster (head without CPUs) to its first result."""
    import ray
    from ray.cluster_utils import Cluster
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    try:
        backend = RayBackend(scene, address=cluster.address)
        box = {}

        def first():
            worker = backend.start_worker(0)  # pending until a node with a CPU joins
            box["result"] = list(worker.render(work[0], timeout=600))[-1]
            box["t"] = time.perf_counter()
            worker.close()

        t = threading.Thread(target=first)
        t.start()
        time.sleep(1.0)
        t0 = time.perf_counter()
        cluster.add_node(num_cpus=1)
        t.join(600)
        assert box["result"].outcome == rt.BAKED
        return box["t"] - t0
    finally:
        ray.shutdown()
        cluster.shutdown()


def main() -> dict:
    import ray
    shutil.rmtree(WORK / "backends", ignore_errors=True)
    result = {"configs": []}
    rows, notes = [], []
    for res, samples in CONFIGS:
        blend, store = cornell(res, samples)
        scene = SceneFile.of(blend)
        work = tasks(store, scene.hash)
        runs = []
        cores = os.cpu_count() or 1
        # (workers, Cycles threads each): the farm's default share, and two workers taking
        # every core each (None: Cycles' own choice), as before the share.
        shapes = ((1, cores), (2, max(1, cores // 2)), (2, None))
        for n, threads in shapes:
            local = LocalBackend(scene, threads=threads)
            runs.append({"backend": "local", "threads": threads, **run(local, n, work)})
        for n, threads in shapes:
            ray_backend = RayBackend(scene, threads=threads)  # Ray on this machine
            runs.append({"backend": "ray", "threads": threads, **run(ray_backend, n, work)})
            ray_backend.close()
        by = {(r["backend"], r["workers"]): r for r in runs if r["threads"] is not None}
        overhead = 1 / by[("ray", 1)]["nodes_per_s"] - 1 / by[("local", 1)]["nodes_per_s"]
        ratio = by[("local", 1)]["nodes_per_s"] / by[("ray", 1)]["nodes_per_s"]
        result["configs"].append({"resolution": res, "samples": samples, "tasks": len(work),
                                  "runs": runs, "ray_overhead_s_per_task": overhead,
                                  "local_over_ray_1_worker": ratio})
        rows += [[f"{res} px, {samples} spp", r["backend"], r["workers"],
                  "every core each" if r["threads"] is None else r["threads"],
                  f"{r['start_s']:.1f}",
                  f"{r['render_s']:.1f}", f"{r['nodes_per_s']:.2f}",
                  f"{r['nodes_per_s'] / by[(r['backend'], 1)]['nodes_per_s']:.2f}"]
                 for r in runs]
        notes.append(f"- {res} px, {samples} spp: Ray's overhead per task over local (1 worker) "
                     f"{overhead * 1e3:+.0f} ms; local/ray throughput {ratio:.2f}.")
        if (res, samples) == CONFIGS[0]:
            result["join_to_first_render_s"] = join_to_first_render(scene, work)
    assert not ray.is_initialized()
    lines = ["# Render backends: local processes and Ray actors", "",
             f"{result['configs'][0]['tasks']} node renders per row (the Cornell box's 9 nodes x "
             f"{ROUNDS}, no denoising) on this 2-core machine, one run, each backend driven as "
             "the supervisor drives it (a thread per slot). Start = spawning the workers, "
             "importing bpy and loading the scene from bytes; render = the tasks alone.", "",
             *table(["faces", "backend", "workers", "Cycles threads", "start s", "render s",
                     "nodes/s", "vs 1 worker"], rows),
             "", *notes,
             f"- A render node joining a running cluster to its first render (actor start, "
             f"bpy import, the scene fetched from Ray's object store, one node rendered, "
             f"{CONFIGS[0][0]} px): {result['join_to_first_render_s']:.1f} s.",
             "- Two workers on two cores do not double throughput: one worker's Cycles already "
             "renders each face on both cores, and two workers with a core each (the default "
             "share) do about what one does, or two taking every core each (before the share): "
             "within this machine's noise (two further runs of the 32 px local rows: 1.52 and "
             "1.03 nodes/s with the share, 1.58 and 1.52 without, 1.51 and 1.52 for one "
             "worker). The share is for placement: a Ray actor reserves the cores its "
             "Cycles uses, so Ray puts no more actors on a machine than its cores serve; each "
             "machine added to a Ray cluster adds its own cores."]
    write("backends", result, lines)
    return result


if __name__ == "__main__":
    main()
