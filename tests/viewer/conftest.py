"""Browser fixtures: headless Chromium (WebGL2 on SwiftShader) driven by Playwright, and a farm
serving the built viewer."""

import pytest

from helpers import CHROMIUM, CHROMIUM_FLAGS, TEST_VIEWER, FarmServer


@pytest.fixture(scope="session")
def browser():
    playwright = pytest.importorskip("playwright.sync_api")
    if not (TEST_VIEWER / "index.html").is_file():
        pytest.fail("viewer/dist-test is not built: run `make test` (it builds the viewer)")
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def viewer_farm(cornell_store):
    """A farm with workers on the baked Cornell box, serving the viewer."""
    root, _ = cornell_store
    with FarmServer(root, "--heat-flush-seconds", "1") as server:
        yield server
