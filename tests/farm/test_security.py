"""Who may do what, against a real server on loopback: the operator's token, hosts and origins,
rate limits, the light-state cap, slow clients, the API docs with no network."""

import shutil
import socket
import time

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from addon.core.store import BAKED, Store

from helpers import CHROMIUM, CHROMIUM_FLAGS, FarmServer

API = "/api/v1"
TOKEN = "s3cret-operator-token"
LIGHT = f"{API}/lights/ceiling_light"


@pytest.fixture
def store(cornell_store, tmp_path):
    out = tmp_path / "store"
    shutil.copytree(cornell_store[0], out)
    return out


@pytest.fixture
def farm(store):
    with FarmServer(store, "--token", TOKEN, "--allowed-origins", "https://site.example",
                    "--locate-rate", "20", "--write-rate", "0", "--max-light-states", "3",
                    "--header-timeout", "1", workers=0) as server:
        yield server


def lights(farm):
    return httpx.get(f"{farm.base}{API}/lights").json()


def test_writes_need_the_operator_token_and_a_refused_one_changes_nothing(farm):
    before = lights(farm)
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
        r = httpx.put(farm.base + LIGHT, json={"energy": 3.0}, headers=headers)
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
        assert r.json()["detail"][0]["loc"] == ["header.authorization"]
        assert lights(farm) == before
    ok = httpx.put(farm.base + LIGHT, json={"energy": 3.0},
                   headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 200 and lights(farm)["lights"]["ceiling_light"]["energy"] == 3.0
    # Visitors read without it.
    for path in ("/scene", "/lights", "/stats", "/failures", "/workers"):
        assert httpx.get(f"{farm.base}{API}{path}").status_code == 200, path


def test_a_foreign_host_is_refused(farm):
    assert httpx.get(f"{farm.base}{API}/scene", headers={"Host": "evil.example"}).status_code \
        == 400
    r = httpx.put(farm.base + LIGHT, json={"energy": 4.0},
                  headers={"Host": "evil.example", "Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 400 and lights(farm)["lights"]["ceiling_light"]["energy"] != 4.0
    assert httpx.get(f"{farm.base}{API}/scene", headers={"Host": "localhost"}).status_code == 200


def test_cross_origin_pages_are_refused_unless_allowed(farm):
    where = {"x": -0.5, "y": -0.5, "z": 0.5}
    evil = httpx.get(f"{farm.base}{API}/locate", params=where,
                     headers={"Origin": "https://evil.example"})
    assert evil.status_code == 403 and evil.json()["detail"][0]["loc"] == ["header.origin"]
    blind = httpx.get(f"{farm.base}{API}/locate", params=where,
                      headers={"Sec-Fetch-Site": "cross-site"})  # an <img> on another site
    assert blind.status_code == 403
    own = httpx.get(f"{farm.base}{API}/locate", params=where, headers={"Origin": farm.base})
    assert own.status_code == 200
    friend = httpx.get(f"{farm.base}{API}/locate", params=where,
                       headers={"Origin": "https://site.example"})
    assert friend.status_code == 200
    assert friend.headers["access-control-allow-origin"] == "https://site.example"
    preflight = httpx.options(farm.base + LIGHT, headers={
        "Origin": "https://site.example", "Access-Control-Request-Method": "PUT",
        "Access-Control-Request-Headers": "authorization, content-type"})
    assert preflight.status_code == 200
    assert "PUT" in preflight.headers["access-control-allow-methods"]
    assert "authorization" in preflight.headers["access-control-allow-headers"].lower()
    ws = f"ws://127.0.0.1:{farm.port}{API}/events"
    with pytest.raises(InvalidStatus):
        connect(ws, origin="https://evil.example", open_timeout=10)
    for origin in (farm.base, "https://site.example"):
        with connect(ws, origin=origin, open_timeout=10) as events:
            assert "hello" in events.recv(timeout=10)
    # Published maps are static files: readable from anywhere.
    answer = httpx.get(f"{farm.base}{API}/locate", params=where).json()
    m = httpx.get(farm.base + answer["served"]["url"], headers={"Origin": "https://evil.example"})
    assert m.status_code == 200


def test_the_locate_rate_limit_answers_429_and_recovers(farm):
    where = {"x": -0.5, "y": -0.5, "z": 0.5}
    with httpx.Client() as client:
        answers = [client.get(f"{farm.base}{API}/locate", params=where) for _ in range(150)]
        codes = [r.status_code for r in answers]
        assert codes[0] == 200 and 429 in codes
        # (A request after the burst may find a token refilled on a slow machine: look at one
        # of the refused ones.)
        limited = next(r for r in answers if r.status_code == 429)
        assert int(limited.headers["retry-after"]) >= 1
        time.sleep(int(limited.headers["retry-after"]) + 0.2)
        assert client.get(f"{farm.base}{API}/locate", params=where).status_code == 200


def test_light_states_are_capped_least_recently_used_first(farm, store):
    with Store(store) as s:
        baked = s.meta["light_key"]
    auth = {"Authorization": f"Bearer {TOKEN}"}
    keys = [httpx.put(farm.base + LIGHT, json={"energy": float(e)}, headers=auth)
            .json()["light_key"] for e in (11, 12, 13, 14, 15)]
    with Store(store) as s:
        kept = set(s.light_keys_by_use())
        current = s.meta["light_key"]
        assert len(kept) == 3 and {baked, keys[-1]} <= kept and current == keys[-1]
        assert s.status(1, baked) == BAKED and s.read_map(1, baked).gi.shape[0] == 6
    for gone in keys[:3]:
        assert not (store / "maps" / gone).exists() and not (store / "published" / gone).exists()
    assert httpx.get(f"{farm.base}{API}/locate",
                     params={"x": -0.5, "y": -0.5, "z": 0.5}).json()["served"] is not None


def test_a_slow_client_is_cut_off(farm):
    t0 = time.perf_counter()
    with socket.create_connection(("127.0.0.1", farm.port), timeout=10) as s:
        s.sendall(b"GET /api/v1/scene HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        closed = False
        for _ in range(20):  # a header line every 0.5 s, never the blank line that ends them
            try:
                s.sendall(b"X-Slow: 1\r\n")
                if s.recv(1, socket.MSG_DONTWAIT) == b"":
                    closed = True
                    break
            except BlockingIOError:
                pass
            except OSError:
                closed = True
                break
            time.sleep(0.5)
    assert closed and time.perf_counter() - t0 < 5  # --header-timeout 1
    assert httpx.get(f"{farm.base}{API}/scene").status_code == 200


def test_the_api_docs_load_with_no_network(farm):
    from playwright.sync_api import sync_playwright
    elsewhere = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        page = browser.new_page()

        def only_the_farm(route):
            if route.request.url.startswith(farm.base):
                return route.continue_()
            elsewhere.append(route.request.url)
            return route.abort()

        page.route("**/*", only_the_farm)
        page.goto(f"{farm.base}{API}/docs")
        page.get_by_text("/api/v1/locate", exact=True).first.wait_for(timeout=60000)
        title = page.inner_text(".title")
        browser.close()
    assert "GI Map Tree farm" in title and not elsewhere, elsewhere


def test_schemathesis_finds_nothing_on_a_farm_with_a_token(store, tmp_path):
    """All of schemathesis' checks, without the token: every write is refused as declared
    (401), every undeclared method still a 405, and nothing else changes."""
    import os
    import subprocess
    import sys
    with FarmServer(store, "--token", TOKEN, "--locate-rate", "0", "--write-rate", "0",
                    workers=0) as farm:
        before = lights(farm)
        proc = subprocess.run(
            [os.path.join(os.path.dirname(sys.executable), "schemathesis"), "run",
             f"{farm.base}{API}/openapi.json", "--checks", "all", "-n", "30",
             "--generation-deterministic", "--request-timeout", "20"],
            capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
        assert lights(farm) == before


def raw_request(farm, data: bytes, timeout=10) -> bytes:
    """Send ``data`` on one connection; everything the server answers before it closes."""
    with socket.create_connection(("127.0.0.1", farm.port), timeout=timeout) as s:
        try:
            s.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered and closed before all of it went
        got = b""
        try:
            while chunk := s.recv(65536):
                got += chunk
        except (ConnectionResetError, socket.timeout):
            pass
    return got


def test_oversized_headers_are_431_and_cost_no_memory(farm):
    import psutil
    server = psutil.Process(farm.proc.pid)
    before = server.memory_info().rss
    for size in (70 * 1024, 16 * 1024 * 1024):
        got = raw_request(farm, b"GET /api/v1/scene HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: "
                          + b"a" * size + b"\r\n\r\n")
        assert got.startswith(b"HTTP/1.1 431 "), got[:200]
        assert b'"too_large"' in got
    assert server.memory_info().rss - before < 32 * 1024 * 1024
    many = b"".join(b"X-H%d: %s\r\n" % (i, b"b" * 1000) for i in range(80))  # 80 KB in all
    got = raw_request(farm, b"GET /api/v1/scene HTTP/1.1\r\nHost: 127.0.0.1\r\n" + many + b"\r\n")
    assert got.startswith(b"HTTP/1.1 431 ")
    assert httpx.get(f"{farm.base}{API}/scene").status_code == 200  # the server is fine


@pytest.mark.parametrize("hosts", [
    [b"127.0.0.1", b"127.0.0.1"], [b"127.0.0.1", b"evil.example"], [b"exa mple"],
    [b"127.0.0.1:8000:9"], [b"ex\x01ample"], [b"[::1"],
])
def test_two_or_malformed_host_headers_are_400(farm, hosts):
    request = b"GET /api/v1/scene HTTP/1.1\r\n" + b"".join(b"Host: %s\r\n" % h for h in hosts) \
        + b"\r\n"
    got = raw_request(farm, request)
    assert got.startswith(b"HTTP/1.1 400 "), got[:200]


def test_a_chunked_body_over_the_limit_is_413_like_a_sized_one(farm):
    chunk = b"x" * 4096
    body = b"".join(b"%x\r\n%s\r\n" % (len(chunk), chunk) for _ in range(5)) + b"0\r\n\r\n"
    got = raw_request(farm, b"PUT /api/v1/lights/ceiling_light HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      b"Authorization: Bearer " + TOKEN.encode() + b"\r\n"
                      b"Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
                      + body)
    assert got.startswith(b"HTTP/1.1 413 "), got[:300]


def test_only_127_0_0_1_and_localhost_count_as_loopback_for_the_token():
    from farm import security
    assert security.is_loopback("127.0.0.1") and security.is_loopback("::1")
    assert security.is_loopback("localhost")
    for host in ("127.0.0.2", "127.1.2.3", "0.0.0.0", "::", "192.0.2.1"):
        assert not security.is_loopback(host), host


def test_one_visitor_cannot_fill_the_render_queue_for_the_others(cornell_blend, tmp_path):
    """A client walking everywhere at once (no rate limit here) queues at most its share of
    renders (--max-queued-per-client); another client, another address, still gets its own."""
    from helpers import run_farm
    store = tmp_path / "store"
    run_farm("bake", cornell_blend, "--out", store, "--depth", "2", "--levels", "1", "--res",
             "8", "--samples", "4", "--no-denoise", check=True)
    with Store(store) as s:
        tree, light = s.tree, s.meta["light_key"]
        new = [k for k in map(int, tree.level_keys(2)) if not s.is_baked(k, light)]
    leaves = [dict(zip("xyz", map(float, tree.node_centre(k)))) for k in new]
    with FarmServer(store, "--locate-rate", "0", "--max-queued-per-client", "8",
                    workers=0) as server:
        flood = httpx.Client(base_url=server.base)
        answers = [flood.get(f"{API}/locate", params=p).json() for p in leaves[:-1]]
        other = httpx.Client(base_url=server.base,
                             transport=httpx.HTTPTransport(local_address="127.0.0.2"))
        answer = other.get(f"{API}/locate", params=leaves[-1]).json()
        depth = float(next(line.split()[1] for line in flood.get(f"{API}/stats").text
                           .splitlines() if line.startswith("gimap_queue_depth ")))
    assert len(answers) > 8 and sum(bool(a["pending"]) for a in answers) == 8
    assert all(a["served"] for a in answers)  # answered all the same: a baked node serves
    assert answer["pending"] == [answer["leaf"]] and depth == 9
