"""The bake command line: one parser and one function behind two doors.

- ``python -m farm bake SCENE.blend --out DIR ...`` (the bpy module), and
- ``blender -b SCENE.blend -c gimap bake --out DIR ...`` (registered by the extension; the .blend
  argument may then be left out, the open file is used).

Progress goes to stderr, the summary to stdout (a JSON object with --json). Exit codes: 0 when
every planned node is baked or rightly skipped, 1 when a node failed or the bake was interrupted,
2 for bad input (one line on stderr, nothing written).

Stopping: SIGTERM, Ctrl-C, or with ``--stop-on-stdin`` a line ``stop`` (or the end of stdin) stop
the bake between faces; finished nodes stay valid and the next run resumes. The stdin door works
on every platform (Windows has no SIGTERM to catch: the add-on's Cancel uses it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from ..core import bases, blendfile, octree as oct, planning, tempdirs
from ..core.octree import Octree
from ..core.settings import DEVICE_CHOICES, BakeSettings, SettingsError, check_depth
from ..core.store import PLACEMENT_KEYS, STATE_KEYS, Store, StoreError
from ..core.tolerances import SPLIT_TOLERANCE

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class InputError(Exception):
    """Bad input: reported as one line and exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse exits with 2 too; keep its one line, drop the usage
        raise InputError(message)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def _key_list(text: str) -> list[int]:
    from ..core.octree import key_level
    try:
        keys = [int(k) for k in text.split(",") if k.strip()]
        for k in keys:
            key_level(k)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"not a list of node keys: {err}") from None
    return keys


def build_parser(blend_required: bool = True) -> argparse.ArgumentParser:
    d = BakeSettings()
    p = _Parser(prog="gimap bake", description="Bake GI cube maps of an octree over a scene.")
    p.add_argument("blend", nargs=None if blend_required else "?", metavar="SCENE.blend",
                   help="the scene to bake" + ("" if blend_required else " (default: open file)"))
    p.add_argument("--out", required=True, type=Path, help="store folder (created if needed)")
    p.add_argument("--depth", type=int, default=3, help="octree depth (leaf level), default 3")
    p.add_argument("--levels", type=int, default=1,
                   help="prebake every node of levels 0..K (default 1), plus the scene camera's "
                        "path from the root to its leaf")
    p.add_argument("--res", type=_positive_int, default=d.resolution, help="face resolution N")
    p.add_argument("--samples", type=_positive_int, default=d.samples, help="Cycles samples")
    p.add_argument("--noise-threshold", type=float, default=d.noise_threshold,
                   help="adaptive sampling noise threshold, 0 for off")
    p.add_argument("--coarse-sample-factor", type=_positive_int, default=d.coarse_sample_factor,
                   metavar="K",
                   help=f"the nodes above the leaf level take K times the samples, at the noise "
                        f"threshold over the square root of K: their maps serve every cell below "
                        f"them that is not baked (default {d.coarse_sample_factor}; 1: as the leaves)")
    p.add_argument("--bounces", type=int, default=d.max_bounces, help="Cycles max bounces")
    p.add_argument("--bounds", default="auto",
                   help="'auto' (all visible meshes) or the name of a box object")
    p.add_argument("--denoise", action=argparse.BooleanOptionalAction, default=d.denoise,
                   help="denoise the GI pass with OpenImageDenoise")
    p.add_argument("--glossy", action=argparse.BooleanOptionalAction, default=d.glossy,
                   help="also store the radiance each node sees (Cycles Combined): the reflection probe that mirrors and metals show in the viewer (on by default); left out when no material is glossy")
    p.add_argument("--bases", action=argparse.BooleanOptionalAction, default=d.bases,
                   help="also store a GI basis per dynamic light (that light alone, unit energy, white) and the rest, so that a light's energy, colour and on/off scale the maps with no render; one more render per dynamic light")
    p.add_argument("--no-prebake", action="store_true",
                   help="set up the store (index, lights, settings, scene.glb) and bake nothing: "
                        "the farm renders every node on demand")
    p.add_argument("--adaptive", action="store_true",
                   help="bake the whole tree down to --depth, splitting a node only where its "
                        "children's GI differs from what warping its own cube predicts (probe "
                        "renders decide); levels 0..K and the camera path are always baked")
    p.add_argument("--split-tolerance", type=float, default=SPLIT_TOLERANCE,
                   help=f"relative GI error above which a node is split (default "
                        f"{SPLIT_TOLERANCE}); with --adaptive")
    p.add_argument("--nodes", type=_key_list, default=None, metavar="KEY,KEY",
                   help="bake exactly these node keys (and nothing else)")
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                   help="Cycles device: auto (the best GPU found, else the CPU; default), cpu, "
                        "or one GPU backend (an error when it is not there)")
    p.add_argument("--stop-on-stdin", action="store_true",
                   help="stop between faces when stdin says 'stop' or ends (how the add-on "
                        "cancels, on every platform)")
    p.add_argument("--progress", choices=("text", "json"), default="text",
                   help="progress lines on stderr: text for people, json for programs")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    return p


def _open_blend(path: Path) -> None:
    import bpy
    if not path.is_file():
        raise InputError(f"scene file {path} does not exist")
    if not os.access(path, os.R_OK):
        raise InputError(f"scene file {path} cannot be read")
    try:
        why = blendfile.refusal(blendfile.saved_version(path), bpy.app.version)
    except (OSError, blendfile.BlendFileError) as err:
        raise InputError(f"cannot open {path} as a .blend file: {err}") from None
    if why:
        raise InputError(f"cannot bake {path}: {why}")
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path), use_scripts=False)
    except RuntimeError as err:
        reason = str(err).strip().splitlines()[-1] if str(err).strip() else "unknown error"
        raise InputError(f"cannot open {path} as a .blend file: {reason}") from None


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".gimap_write_test_{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise InputError(f"output folder {out} cannot be written: {err.strerror}") from None


def _progress_json(info: dict) -> None:
    print("GIMAP_PROGRESS " + json.dumps(info, sort_keys=True), file=sys.stderr, flush=True)


def _progress_line(info: dict) -> None:
    print(f"[{info['i']:>4}/{info['n']}] level {info['level']} node {info['key']:<8} "
          f"{info['status']:<13} {info['seconds']:6.2f}s  ETA {info['eta']:6.1f}s",
          file=sys.stderr, flush=True)


@contextlib.contextmanager
def quiet_stdout():
    """Blender prints a line per saved render to the process's stdout (C level); silence it so
    stdout holds the summary alone and stderr the progress lines."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def run(argv: list[str], blend_required: bool = True) -> int:
    """Parse ``argv`` (without the program name), bake, print the summary; return the exit code."""
    # A terminated bake (Cancel in Blender sends SIGTERM) stops between faces: temporary files
    # are removed and finished nodes stay valid.
    global _terminated
    _terminated = False
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        args = build_parser(blend_required).parse_args(argv)  # --help prints here
        if args.stop_on_stdin:
            threading.Thread(target=_watch_stdin, daemon=True, name="gimap-stdin").start()
        tempdirs.clean_stale()  # what killed bakes left (`python -m farm bake` runs in a
        # private TMPDIR of its own, see farm/__main__.py)
        with quiet_stdout():
            code, summary = _run(args)
        print(summary, flush=True)
        return code
    except InputError as err:
        print(f"gimap bake: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("gimap bake: interrupted; finished nodes are kept, run again to resume",
              file=sys.stderr)
        return EXIT_FAILED
    finally:
        signal.signal(signal.SIGTERM, previous)


_terminated = False


def _watch_stdin():
    """--stop-on-stdin: a line 'stop', or stdin's end (the parent went away), stops the bake."""
    global _terminated
    for line in sys.stdin:
        if line.strip() == "stop":
            break
    _terminated = True


def _terminate(signum, frame):
    """SIGTERM: stop between faces (an exception raised here could surface inside a Blender
    callback during a render and be swallowed there; a flag polled by the runner cannot)."""
    global _terminated
    _terminated = True


def _run(args: argparse.Namespace) -> tuple[int, str]:
    try:
        settings = BakeSettings(resolution=args.res, samples=args.samples,
                                noise_threshold=args.noise_threshold, max_bounces=args.bounces,
                                denoise=args.denoise, glossy=args.glossy, bases=args.bases,
                                coarse_sample_factor=args.coarse_sample_factor)
        depth = check_depth(args.depth)
    except SettingsError as err:
        raise InputError(str(err)) from None
    if not 0 <= args.levels <= depth:
        raise InputError(f"levels must be 0..depth ({depth}), got {args.levels}")
    if not 0 <= args.split_tolerance < 100:
        raise InputError(f"split tolerance must be 0 up to below 100, got {args.split_tolerance}")
    if args.adaptive and (args.nodes is not None or args.no_prebake):
        raise InputError("--adaptive plans the nodes itself: leave out --nodes and --no-prebake")
    import bpy
    # Importing bpy sets Blender's own signal handlers; ours for SIGTERM goes on top.
    signal.signal(signal.SIGTERM, _terminate)
    if args.blend is not None:
        _open_blend(Path(args.blend))
    from . import device, export, lights, runner, scene_query
    try:
        used_device = device.select(args.device)
    except device.DeviceError as err:
        raise InputError(str(err)) from None
    scene = bpy.context.scene
    bounds_name = None if args.bounds == "auto" else args.bounds
    try:
        lo, hi = scene_query.scene_bounds(scene, bounds_name)
    except KeyError:
        raise InputError(f"no object named {args.bounds!r} for --bounds") from None
    except ValueError as err:
        raise InputError(str(err)) from None
    # The bounds box is not scene: workers hide it from renders and ray casts, the export
    # leaves it out.
    excluded = [bounds_name] if bounds_name else []
    how = scene_query.hidden(scene.objects[bounds_name]) if bounds_name else None
    if how:
        print(f"gimap bake: warning: the bounds object {bounds_name!r} is {how}; its box is the "
              "bounds all the same", file=sys.stderr)
    state = lights.dynamic_light_state(scene)
    if settings.bases and len(state) > bases.MAX_LIGHTS:
        raise InputError(f"--bases takes at most {bases.MAX_LIGHTS} dynamic lights; the scene "
                         f"has {len(state)}: mark fewer lights dynamic")
    _check_writable(args.out)
    tree = Octree(lo, hi, depth)
    try:
        store = Store.create(args.out, Path(bpy.data.filepath).stem or scene.name, tree,
                             settings.resolution,
                             PLACEMENT_KEYS if settings.bases else STATE_KEYS)
    except StoreError as err:
        raise InputError(str(err)) from None
    started = time.perf_counter()
    with store:
        light = store.put_light_state(state)
        store.set_meta("light_key", light)
        store.set_meta("baked_light_key", light)  # kept by the farm's light-state cap
        store.set_meta("dynamic_lights", sorted(state))
        store.set_meta("static_lights", lights.static_lights(scene))
        # Cycles' pixel filter: the viewer's refinement at rest draws its sub-pixel offsets from it.
        store.set_meta("pixel_filter", {"type": scene.cycles.pixel_filter_type,
                                        "width": scene.cycles.filter_width})
        store.set_meta("bake_settings", json.loads(settings.to_json()))
        # The farm renders missing nodes from this file: the artist's own (the add-on bakes the
        # saved file itself, never a temporary copy).
        store.set_meta("blend_path", str(Path(bpy.data.filepath).resolve()))
        # Which Blender the farm must run to render missing nodes from it (README, "Blender
        # versions"): the file's, or newer.
        store.set_meta("blender", {"file_saved_by": blendfile.version_text(bpy.data.version[:2]),
                                   "baked_with": bpy.app.version_string})
        store.set_meta("device", used_device)
        store.set_meta("excluded_objects", excluded)
        starts = [tuple(scene.camera.matrix_world.translation)] if scene.camera else []
        if args.nodes is not None:
            bad = [k for k in args.nodes if oct.key_level(k) > depth]
            if bad:
                raise InputError(f"nodes {bad} are deeper than the tree's depth {depth}")
            keys = args.nodes
        else:
            # An adaptive bake keeps levels 0..K and the camera's path; its split test decides
            # the rest, the camera's rings too.
            keys = [] if args.no_prebake else planning.plan_prebake(
                tree, args.levels, starts, rings=not args.adaptive)
        print(f"gimap bake: {len(keys)} nodes (depth {depth}, levels 0..{args.levels}"
              f"{', camera path and rings' if starts else ''}), {settings.resolution}px faces, "
              f"{settings.samples} samples ({settings.for_level(0, depth).samples} above the "
              f"leaves), light key {light}, device {used_device}", file=sys.stderr)
        progress = _progress_json if args.progress == "json" else _progress_line
        if args.adaptive:
            store.set_meta("split_tolerance", args.split_tolerance)
            summary = runner.bake_adaptive(scene, store, settings, light, args.split_tolerance,
                                         always_bake=keys, progress=progress,
                                         should_cancel=lambda: _terminated)
        else:
            summary = runner.bake(scene, store, keys, settings, light, progress=progress,
                                should_cancel=lambda: _terminated)
        export.export_gltf(args.out, scene, exclude=excluded)
        export.export_world(args.out, scene)
        export.export_view(args.out, scene)
    # What a node holds and costs: one GI, or the rest's and one a dynamic light (a render each).
    n_bases = 1 + len(state) if settings.bases and state else 0
    result = {**summary.as_dict(), "store": str(args.out.resolve()), "light_key": light,
              "device": used_device, "bases": n_bases,
              "total_seconds": round(time.perf_counter() - started, 3)}
    if args.json:
        text = json.dumps(result, sort_keys=True)
    else:
        text = (f"{runner.counts_text(result)} of {result['planned']} nodes in "
                f"{result['total_seconds']:.1f}s ({result['seconds_per_node']:.2f}s per baked "
                f"node)\nbackground faces {result['background_faces']}, probe renders "
                f"{result['probes']} ({result['probe_seconds']:.1f}s)"
                + (f"\nglossy pass left out: {result['glossy_skipped']}"
                   if result["glossy_skipped"] else "")
                + (f"\nGI bases: {n_bases} a node (the rest and {n_bases - 1} dynamic lights): "
                   f"{n_bases} renders a face" if n_bases else "")
                + f"\ndevice: {used_device}\nstore: {result['store']}")
    return (EXIT_OK if summary.ok else EXIT_FAILED), text


def gimap_command(argv: list[str]) -> int:
    """Handler of ``blender -b SCENE.blend -c gimap bake ...``: the open file is the scene."""
    if not argv or argv[0] != "bake":
        print("usage: blender -b SCENE.blend -c gimap bake --out DIR [options]", file=sys.stderr)
        return EXIT_BAD_INPUT
    return run(argv[1:], blend_required=False)


def register_cli():
    """Register ``blender -c gimap ...`` (Blender 4.2+); returns the handle to unregister."""
    import bpy
    return bpy.utils.register_cli_command("gimap", gimap_command)
