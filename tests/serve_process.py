"""Start `ppam serve` as a real subprocess on a free loopback port with its own data directory
(used by the API and browser tests), and stop it (and its rig process) afterwards."""

from __future__ import annotations

import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

TOKEN = "test-operator-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
STARTUP_S = 90.0


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 32768, 60999


def free_port() -> int:
    """A free port whose next one is free too: `ppam serve` puts its e-stop listener there.
    Chosen below the kernel's ephemeral range: a port the kernel hands out (port 0) is in that
    range, where every outgoing connection of the suite (httpx, Chromium) can take its neighbour
    between this check and the service's bind."""
    lo, hi = _ephemeral_range()
    below = (10000, lo - 2) if lo > 12000 else (hi + 1, 65534)
    rng = random.SystemRandom()
    while True:
        port = rng.randint(*below)
        if _port_free(port) and _port_free(port + 1):
            return port


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


@dataclass
class Served:
    url: str
    data_dir: Path
    proc: subprocess.Popen
    log_path: Path
    estop_url: str = ""

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    @property
    def port(self) -> int:
        return int(self.url.rsplit(":", 1)[1])

    @property
    def cookie(self) -> str:
        """The session cookie's name: one per port (server.web.auth.cookie_name)."""
        return f"ppam_session_{self.port}"


# The suite's services give their web process's event loop 2 s before the deadman ends a run: on a
# loaded CI host (3 workers, Chromium, the load test) that loop can stall for longer than the
# default 0.25 s. The deadman's own tests (tests/test_estop_path.py) run at the default.
SUITE_DEADMAN_S = 2.0


def start_serve(data_dir: Path, token: str | None = TOKEN, env_extra: dict[str, str] | None = None,
                deadman_s: float | None = SUITE_DEADMAN_S, args: tuple[str, ...] = ()) -> Served:
    """`env_extra`: more environment for the service (e.g. PPAM_MAX_VIEWERS, PPAM_ALLOWED_HOSTS);
    `deadman_s` None: the service's default; `args`: more `ppam serve` options. The service takes
    any free ports (`--port 0`: its e-stop listener too) and the banner says which: ports chosen
    here and bound there could be taken in between by another test process."""
    env = dict(os.environ)
    env.pop("PPAM_TOKEN", None)
    if token is not None:
        env["PPAM_TOKEN"] = token
    env.update(env_extra or {})
    fd, name = tempfile.mkstemp(prefix="serve-", suffix=".log", dir=data_dir.parent)
    log_path = Path(name)
    exe = Path(sys.executable).with_name("ppam")
    extra = [*(() if deadman_s is None else ("--deadman-s", str(deadman_s))), *args]
    with os.fdopen(fd, "w") as fh:
        proc = subprocess.Popen([str(exe), "serve", "--port", "0", "--data", str(data_dir), *extra],
                                stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    served = Served("", data_dir, proc, log_path)
    deadline = time.monotonic() + STARTUP_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"ppam serve exited with {proc.returncode}:\n{log_path.read_text()}")
        if not served.url:
            banner = BANNER.search(served.log())
            if banner:
                served.url, served.estop_url = banner.group("url"), banner.group("estop")
        if served.url:
            try:
                if httpx.get(served.url + "/api/health", timeout=2.0).status_code == 200:
                    return served
            except httpx.HTTPError:
                pass
        time.sleep(0.25)
    stop_serve(served)
    raise RuntimeError(f"ppam serve did not answer within {STARTUP_S} s:\n{log_path.read_text()}")


# `ppam serve`'s banner (server/cli/serve.py): its URL, then its e-stop listener's
BANNER = re.compile(r"open (?P<url>http://[^\s/]+)/\n(?:.*\n)*?Emergency stop for scripts: POST (?P<estop>\S+) ")


def stop_serve(served: Served) -> None:
    """SIGTERM (uvicorn shuts down, the web process stops its controller); then the group, by id."""
    proc = served.proc
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5.0)
    try:  # the rig process is in the same session: make sure nothing outlives the test
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


class SharedServe:
    """The one `ppam serve` that a test process's tests share (tests/conftest.py's `served`):
    started when a module first needs it, stopped when the next module needs it no more, and
    started again, in a new data directory, by a later module that needs it."""

    def __init__(self) -> None:
        self._served: Served | None = None

    def get(self, new_data_dir: Callable[[], Path]) -> Served:
        if self._served is None:
            self._served = start_serve(new_data_dir())
        return self._served

    def stop(self) -> None:
        if self._served is not None:
            stop_serve(self._served)
            self._served = None


SHARED = SharedServe()


def wait_status(client: httpx.Client, run_id: int, statuses: tuple[str, ...], timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        run = client.get(f"/api/runs/{run_id}").json()
        if run["status"] in statuses or time.monotonic() > deadline:
            return run
        time.sleep(0.1)


def fresh_service(c: httpx.Client) -> None:
    """No run going, the lease ours, the rig reset, the default configuration (operator client).
    A test before may have sent wrong tokens from this address: they are limited (429 with
    Retry-After, server/web/login_limit.py), so wait that out first, as any script would."""
    for _ in range(100):
        r = c.post("/api/lease", json={"force": True})
        if r.status_code != 429:
            break
        time.sleep(min(2.0, float(r.headers.get("retry-after", "1"))))
    health: dict = {}
    for _ in range(1200):  # a run, a procedure or a sweep of an earlier test may still be ending
        health = c.get("/api/health").json()
        ctl = health["controller"]
        if ctl.get("run_id") is not None:
            c.post(f"/api/runs/{ctl['run_id']}/stop")
        elif ctl.get("state") == "tripped":
            c.post("/api/reset")
        elif not ctl.get("activity") and not health.get("web_activity"):
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"the shared service did not come back to idle: {health}")
    assert c.put("/api/config", json={}).status_code == 200


@contextmanager
def slow_upload(served: Served):
    """A client whose request body is still arriving: the one kind of connection uvicorn's graceful
    shutdown waits for (a websocket it closes at once with 1012, an idle keep-alive it drops)."""
    port = int(served.url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=10.0) as sock:
        sock.sendall(f"POST /api/runs HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                     f"Authorization: {AUTH['Authorization']}\r\nContent-Type: application/json\r\n"
                     "Content-Length: 1000\r\n\r\n{".encode())
        yield sock
