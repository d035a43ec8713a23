"""Command line of the farm: ``python -m farm bake|scene ...``.

``bake`` and ``scene`` run Blender through the bpy module; they import it only when called, so
the server process never imports bpy.
"""

from __future__ import annotations

import argparse
import sys

USAGE = """usage: python -m farm COMMAND ...

commands:
  bake SCENE.blend --out DIR [options]   bake GI maps into a store (see: bake --help)
  scene {demo,cornell} OUT.blend          build and save a generated scene
"""


def scene_main(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m farm scene")
    p.add_argument("name", choices=("demo", "cornell"))
    p.add_argument("out", help="where to save the .blend")
    args = p.parse_args(argv)
    from addon.blender import cli, scenes
    with cli.quiet_stdout():
        path = scenes.build_and_save(args.name, args.out)
    print(f"saved {args.name} scene to {path}", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, end="")
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command == "bake":
        from addon.blender import cli
        return cli.run(rest)
    if command == "scene":
        return scene_main(rest)
    print(f"python -m farm: unknown command {command!r}\n{USAGE}", file=sys.stderr, end="")
    return 2


if __name__ == "__main__":
    sys.exit(main())
