"""The viewer's requests, counted in headless Chromium against a real farm (issue 14).

A scripted walk drives the real frame loop (the camera moved each frame): along a node boundary
the client sends at most one batch (GET /api/v1/around: the camera's node and the nodes around
it, for the blended warp) per node change (plus one prefetch per target node), asks made while a
batch is in flight collapse into one for the latest position, and an answer older than the one
shown is never shown. The client sends no plain locate at all.
"""

import time

import pytest

from helpers import CHROMIUM  # noqa: F401  (the browser fixture's executable)

Y_THREE, Z_PATH = 0.7, (0.2, 0.6)  # Blender z = 0.7 (three y), Blender y from -0.2 to -0.6


@pytest.fixture
def page(browser, viewer_farm):
    page = browser.new_page(viewport={"width": 320, "height": 200})
    page.locates = []
    page.on("request", lambda r: page.locates.append(r.url)
            if "/api/v1/locate" in r.url or "/api/v1/around" in r.url else None)
    page.goto(f"{viewer_farm.base}/")
    page.wait_for_function("window.__gimap && (window.__gimap.state.giReady || window.__gimap.error)",
                           timeout=90000)
    assert page.evaluate("window.__gimap.error || ''") == ""
    # The counts are of the requests the camera's moves cause: node-ready and light events from
    # renders that other tests queued on the shared farm would add upgrades at random moments.
    page.evaluate("window.__gimap.client.onEvent = () => {}")
    yield page
    page.close()


WALK = """async (path) => {
  const g = window.__gimap, leaves = [];
  const frame = () => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
  for (const p of path) {
    g.camera.position.set(...p);
    g.controls.target.set(p[0] - 1.0, p[1], p[2]);
    await frame();
    leaves.push(g.client.leaf);
  }
  await g.client.locating;
  return leaves;
}"""


def walk(page, path):
    before = len(page.locates)
    leaves = page.evaluate(WALK, [list(p) for p in path])
    time.sleep(0.5)  # requests the last frames sent
    changes = sum(a != b for a, b in zip(leaves, leaves[1:]))
    return len(page.locates) - before, changes, leaves


def test_walking_along_a_boundary_sends_one_locate_per_node_change(page):
    # Start on the path, then walk 100 frames along the plane x = 0 (a boundary of every level
    # below the root), jittering 5 mm across it: float noise and a shaky hand.
    steps = 100
    path = [((0.005 if i % 2 else -0.005), Y_THREE,
             Z_PATH[0] + (Z_PATH[1] - Z_PATH[0]) * i / steps) for i in range(steps)]
    walk(page, path[:3])
    sent, changes, leaves = walk(page, path)
    assert changes == 0, leaves  # the hysteresis band holds the leaf
    # The old client sent a prefetch every frame near the boundary (about 100 here).
    assert sent <= 1, sent


def test_crossing_nodes_costs_one_locate_each_and_a_prefetch_at_most(page):
    steps = 60
    path = [(-0.5 + 1.0 * i / steps, Y_THREE, 0.5) for i in range(steps + 1)]
    walk(page, path[:2])
    sent, changes, leaves = walk(page, path)
    assert changes == 1, leaves
    assert sent <= 2 * changes, (sent, changes)


def test_asks_during_a_slow_locate_collapse_and_a_late_answer_is_never_shown(page):
    """The first locate is held by the network until two more asks have been made; those become
    one, for the latest position; the view ends on that position's node, and an answer older
    than the one shown is refused. The first request is released by the page itself after its
    third move, not after a fixed time: on a busy machine two frames can take longer than any
    fixed hold. Prefetches are off here (OrbitControls' damping moves the camera a little after
    each jump, and a prefetch near a face is a request of its own); test_crossing_nodes counts
    them."""
    held = []

    def hold_first(route):
        if held:
            route.continue_()
        else:
            held.append(route)

    def release():
        if held:
            held[0].continue_()

    page.expose_function("releaseFirstLocate", release)
    page.route("**/api/v1/around*", hold_first)
    before = len(page.locates)
    result = page.evaluate("""async () => {
        const g = window.__gimap, c = g.client;
        c.prefetch = async () => {};
        const frame = () => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
        const go = async (p) => { g.camera.position.set(...p);
                                  g.controls.target.set(p[0] - 1, p[1], p[2]); await frame(); };
        const asked0 = c.asked;
        await go([-0.5, 0.5, 0.5]);   // a new leaf: its locate is held by the network
        await go([0.5, 0.5, 0.5]);    // two more leaves while it is held ...
        await go([0.5, 1.5, -0.5]);   // ... the latest wins (three.js coordinates)
        await window.releaseFirstLocate();
        while (c.locating) await c.locating;
        for (let i = 0; i < 600 && c.shown < c.asked; i++) await frame();  // maps downloading
        const shownKey = c.current.key, shownSeq = c.shown;
        const stale = { leaf: 1, light_key: c.lightKey, served: { key: 1, level: 0, url: 'x' } };
        const applied = await c.apply(shownSeq - 1, stale);  // an older answer arriving late
        return { leaf: c.served.leaf, shownKey, keyAfter: c.current.key, applied,
                 batches: c.asked - asked0,
                 expected: c.tree.locateKey(c.space.toBlender([0.5, 1.5, -0.5])) };
    }""")
    page.unroute("**/api/v1/around*")
    assert held, "the first locate never reached the network"
    assert result["batches"] == 2, result  # three asks, two batches ...
    assert len(page.locates) - before == 2, page.locates[before:]  # ... and two requests
    assert all("/api/v1/around" in u for u in page.locates[before:])
    assert result["leaf"] == result["expected"], result
    assert result["applied"] is False and result["keyAfter"] == result["shownKey"]
