"""``python -m farm publish STORE OUT``: a folder any static host serves (addon/core/publish.py
writes it; docs/publish.md specifies it). The panel's Publish for Web calls the same code."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from addon.core import publish as core
from addon.core.store import Store, StoreError


def main(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m farm publish",
                                description="Write a folder any static host serves: the "
                                            "viewer, the scene and the baked GI maps.")
    p.add_argument("store", help="store folder made by `bake`")
    p.add_argument("out", help="folder to publish into (made if missing; publishing again "
                               "writes only what changed)")
    p.add_argument("--lights", metavar="FILE", default=None,
                   help="JSON list of the light keys to publish (default: the store's current "
                        "light state)")
    p.add_argument("--levels", type=int, default=None, metavar="L",
                   help="publish levels 0 .. L only (default: every level)")
    p.add_argument("--farm", default=None, metavar="URL",
                   help="a farm this folder's viewers may ask for renders and light changes "
                        "(it must allow this site's origin: serve --allowed-origins)")
    p.add_argument("--viewer", default=str(core.VIEWER_DIST), metavar="DIR",
                   help="the viewer build to copy in (default: viewer/dist)")
    p.add_argument("--no-viewer", dest="viewer", action="store_const", const=None,
                   help="leave the viewer app out (a three.js app of your own loads the folder)")
    p.add_argument("--prune", action="store_true",
                   help="remove earlier publishes' files the new manifest does not name")
    args = p.parse_args(argv)
    if args.farm is not None and not args.farm.startswith(("http://", "https://")):
        p.error("--farm must be an http:// or https:// URL")
    try:
        keys = None
        if args.lights:
            with Store(args.store) as store:
                keys = core.read_light_keys(Path(args.lights), store)
        summary = core.publish(args.store, args.out, keys, args.levels,
                          Path(args.viewer) if args.viewer else None, args.farm, args.prune)
    except (core.PublishError, StoreError) as err:
        print(f"python -m farm publish: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"python -m farm publish: error: {err.filename or args.out}: "
              f"{err.strerror or err}", file=sys.stderr)
        return 2
    print(summary.line(), file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
