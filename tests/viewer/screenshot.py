"""Save a screenshot of the viewer once its GI has arrived (headless Chromium, SwiftShader).

    .venv/bin/python tests/viewer/screenshot.py http://127.0.0.1:8000/ shot.png [--size 1280x720]

``chromium --headless --screenshot`` cannot do this: it shoots when the page's load event fires,
before the scene, the shaders and the first GI map have arrived (``--virtual-time-budget`` does
not wait for WebGL work), so it captures "loading...". This waits for the viewer to say it shows
GI (``window.__gimap.state.giReady``), lets the cross-fade finish, then shoots.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers import CHROMIUM, CHROMIUM_FLAGS  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("url")
    p.add_argument("out", type=Path)
    p.add_argument("--size", default="1280x720", help="viewport WIDTHxHEIGHT (default 1280x720)")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for GI")
    p.add_argument("--hide-ui", action="store_true", help="hide the panel and the stats")
    args = p.parse_args(argv)
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        p.error(f"--size must be WIDTHxHEIGHT, got {args.size!r}")
    from playwright.sync_api import Error, sync_playwright
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": width, "height": height})
        try:
            page.goto(args.url)
            page.wait_for_function(
                "window.__gimap && (window.__gimap.state.giReady || window.__gimap.error)",
                timeout=args.timeout * 1000)
            error = page.evaluate("window.__gimap.error || ''")
            if error:
                print(f"screenshot: the viewer failed: {error}", file=sys.stderr)
                return 1
            page.wait_for_function("window.__gimap.client.fade >= 1", timeout=30000)
            if args.hide_ui:
                page.evaluate("document.querySelector('.lil-gui').style.display = 'none';"
                              "document.getElementById('stats').style.display = 'none'")
            frames = page.evaluate("window.__gimap.state.frames")
            # and the frames at rest averaged (viewer/src/accumulate.js)
            page.wait_for_function(f"window.__gimap.state.frames > {frames + 3} && "
                                   "window.__gimap.state.converged", timeout=120000)
            page.screenshot(path=str(args.out))
        except Error as err:
            print(f"screenshot: {str(err).splitlines()[0]}", file=sys.stderr)
            return 1
        finally:
            browser.close()
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
