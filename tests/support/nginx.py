"""nginx (Debian's nginx-light) serving folders, as an operator or a static host would: the
farm benchmark's baseline and the published folder's test (no farm process at all)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import httpx

from helpers import free_port

#: What a CDN is told about content-named files (farm/published.py says the same).
IMMUTABLE = "public, max-age=31536000, immutable"


#: What a host that compresses compresses (nginx always compresses text/html when on). The maps
#: (PNG, EXR) are compressed already.
COMPRESSED_TYPES = "application/javascript text/css application/json model/gltf-binary"


class Nginx:
    """nginx on a free loopback port. ``locations``: URL prefix ("/maps/") -> (folder, cache
    header or None); ``workdir``: its config, logs and temporary folders; ``gzip``: compress
    responses of COMPRESSED_TYPES, as many static hosts and CDNs do."""

    def __init__(self, workdir, locations: dict[str, tuple[Path, str | None]],
                 gzip: bool = False):
        if shutil.which("nginx") is None:
            raise RuntimeError("nginx is not installed (make test installs nginx-light)")
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.dir = Path(workdir)
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir.mkdir(parents=True)
        blocks = []
        for prefix, (folder, cache) in locations.items():
            header = f'add_header Cache-Control "{cache}";' if cache else ""
            blocks.append(f"location {prefix} {{ alias {os.path.abspath(folder)}/; {header} }}")
        # Started as root, nginx's workers become nobody, who cannot read pytest's private
        # temporary folders: they stay this user (a test server on loopback).
        user = "user root;" if os.geteuid() == 0 else ""
        (self.dir / "nginx.conf").write_text(f"""
{user}
worker_processes auto;
daemon off;
pid {self.dir}/nginx.pid;
error_log {self.dir}/error.log;
events {{ worker_connections 1024; }}
http {{
    include /etc/nginx/mime.types;
    types {{ model/gltf-binary glb; }}
    access_log off;
    {f"gzip on; gzip_types {COMPRESSED_TYPES}; gzip_min_length 1024;" if gzip else ""}
    client_body_temp_path {self.dir}/body;
    proxy_temp_path {self.dir}/proxy;
    fastcgi_temp_path {self.dir}/fastcgi;
    uwsgi_temp_path {self.dir}/uwsgi;
    scgi_temp_path {self.dir}/scgi;
    server {{
        listen 127.0.0.1:{self.port};
        {chr(10).join(blocks)}
    }}
}}
""")

    def __enter__(self):
        self.proc = subprocess.Popen(["nginx", "-c", str(self.dir / "nginx.conf"),
                                      "-p", str(self.dir)])
        deadline = time.time() + 10
        while time.time() < deadline:
            try:
                httpx.get(f"{self.base}/", timeout=1)
                return self
            except httpx.HTTPError:
                time.sleep(0.1)
        self.proc.kill()
        raise RuntimeError(f"nginx did not start: {(self.dir / 'error.log').read_text()[-500:]}")

    def __exit__(self, *exc):
        self.proc.send_signal(signal.SIGQUIT)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
