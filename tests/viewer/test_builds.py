"""The viewer's two builds: what visitors get carries no test page or hook; the tests' build does.

No browser: the built files and a farm (in process) serving each build.
"""

import pytest
from starlette.testclient import TestClient

from addon.core.octree import Octree
from addon.core.store import Store
from farm.app import asgi_app
from farm.routes import VIEWER_DIST
from farm.service import Farm
from helpers import TEST_VIEWER

TEST_PAGES = ("warp_test.html", "probe_grid.html")


def built_text(folder) -> str:
    return "".join(p.read_text(errors="replace") for p in (folder / "assets").glob("*.js"))


@pytest.fixture
def store_root(tmp_path):
    with Store.create(tmp_path, "empty", Octree((0, 0, 0), (1, 1, 1), 1), 4) as s:
        s.set_meta("light_key", s.put_light_state({}))
    return tmp_path


def test_the_visitors_build_has_the_viewer_alone():
    if not (VIEWER_DIST / "index.html").is_file():
        pytest.fail("viewer/dist is not built: run `make test` (it builds the viewer)")
    assert sorted(p.name for p in VIEWER_DIST.glob("*.html")) == ["index.html"]
    js = built_text(VIEWER_DIST)
    assert "__gimap" not in js and "timeFrames" not in js and "restingFrame" not in js
    assert "GIClient" in js or "api/v1/around" in js  # the viewer itself is in there


def test_the_tests_build_has_their_pages_and_hooks():
    assert {p.name for p in TEST_VIEWER.glob("*.html")} == {"index.html", *TEST_PAGES}
    assert "__gimap" in built_text(TEST_VIEWER)


@pytest.mark.parametrize("viewer, pages", [(None, ()), (TEST_VIEWER, TEST_PAGES)])
def test_a_farm_serves_the_pages_of_its_build(store_root, viewer, pages):
    with TestClient(asgi_app(Farm(store_root, workers=0), viewer=viewer)) as client:
        assert client.get("/").status_code == 200
        for page in TEST_PAGES:
            r = client.get(f"/{page}")
            assert r.status_code == (200 if page in pages else 404), page
            if page not in pages:
                assert r.json()["detail"][0]["type"] == "not_found"
