"""A new student's first session (and the empty-JIT-cache guarantee): `pip install .`
(not editable) into a fresh environment, then `ppam run` and `ppam serve` from a directory that
is not the checkout, with the data in $PPAM_DATA.

numba keys its on-disk cache by the source file's path, so the installed copy starts with no
compiled kernel at all: every kernel compiles during this test, and none of that may happen
inside a watched section (a compile there stalls the loop and trips the watchdog). `ppam run`
compiles the simulator's and the loop's kernels; `ppam serve` then loads those and compiles the
procedures' (the valve and leak tests) before their first watched tick. One install pays each
compile once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import httpx
from serve_process import free_port, wait_status

ROOT = Path(__file__).resolve().parents[1]
STARTUP_S = 300.0  # generous: with an empty cache the procedures' kernels compile first (minutes on a loaded host)


def _install_wheel(tmp_path: Path) -> Path:
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "-w", str(wheels), str(ROOT)],
                   check=True, cwd=tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          check=True, capture_output=True, text=True).stdout.strip()
    wheel = next(wheels.glob("ppam-*.whl"))
    clean_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # nothing of the checkout on the path
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", str(wheel)],
                   check=True, cwd=tmp_path, env=clean_env)
    # The dependencies (numpy, numba, ...) come from the test environment; ppam itself only from the
    # wheel (the .pth is written after the install, so pip does not take the checkout's ppam for it).
    Path(site, "test_dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return venv


def _compiled(venv: Path) -> set[str]:
    return {p.name for p in venv.rglob("*.nbc")}


def _serve_login_page(url: str, proc: subprocess.Popen, log: Path) -> httpx.Response:
    deadline = time.monotonic() + STARTUP_S
    while time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        try:
            return httpx.get(url + "/login", timeout=2.0)
        except httpx.HTTPError:
            time.sleep(0.25)
    raise AssertionError(f"no login page after {STARTUP_S} s:\n{log.read_text()}")


def test_a_fresh_non_editable_install_compiles_its_kernels_outside_watched_sections_and_serves_from_ppam_data(
        tmp_path: Path) -> None:
    venv = _install_wheel(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    data = tmp_path / "lab-data"
    env = {k: v for k, v in os.environ.items() if k not in ("PPAM_TOKEN", "PYTHONPATH", "NUMBA_CACHE_DIR")}
    env["PPAM_DATA"] = str(data)
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import server.web.app as a; print(a.__file__)"],
                           check=True, capture_output=True, text=True, cwd=elsewhere, env=env).stdout.strip()
    assert where.startswith(str(venv)), where  # the installed copy, not the checkout
    assert not _compiled(venv)  # an empty JIT cache

    run = subprocess.run([str(venv / "bin" / "ppam"), "run", "--json", "--set", "run.duration_s=0.5",
                          "--set", "energy.start_s=0.1"], cwd=elsewhere, env=env, capture_output=True, text=True,
                         timeout=900)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["loop"]["ticks"] == 250  # every tick, no trip
    after_run = _compiled(venv)
    assert after_run  # it really compiled from scratch, into the installed copy's cache

    port = free_port()
    log = tmp_path / "serve.log"
    proc = subprocess.Popen([str(venv / "bin" / "ppam"), "serve", "--port", str(port)], cwd=elsewhere, env=env,
                            stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        page = _serve_login_page(url, proc, log)
        assert page.status_code == 200 and "token" in page.text.lower()
        token = (data / "token").read_text().strip()  # generated into $PPAM_DATA, not ./data
        assert not (elsewhere / "data").exists()
        with httpx.Client(base_url=url, timeout=30.0) as browser:
            assert browser.post("/login", data={"token": token, "name": "installer"}).status_code in (200, 303)
            dashboard = browser.get("/")
            assert dashboard.status_code == 200
            assert "<html" in dashboard.text.lower() and "viser" in dashboard.text.lower()
            # the package data: the workspace page and its assets, the vendored uPlot, the API docs
            for path in ("/workspace", "/workspace/assets/workspace.js", "/workspace/assets/uPlot.iife.min.js",
                         "/docs", "/static/swagger-ui/swagger-ui-bundle.js"):
                assert browser.get(path).status_code == 200, path
        with httpx.Client(base_url=url, timeout=600.0, headers={"Authorization": f"Bearer {token}"}) as op:
            assert op.post("/api/lease", json={"force": True}).status_code == 200
            valve = op.post("/api/valve-test", json={"muscle": 1, "signal": "inlet_a"})
            assert valve.status_code == 200 and valve.json()["pass"] is True, valve.text
            leak = op.post("/api/leak-test", json={"muscle": 1, "hold_s": 0.5})
            assert leak.status_code == 200 and leak.json()["pass"] is True, leak.text
            created = op.post("/api/runs", json={"run": {"duration_s": 0.3}, "energy": {"start_s": 0.1}})
            assert created.status_code == 201, created.text
            assert wait_status(op, created.json()["id"], ("done", "aborted", "failed"))["status"] == "done"
            health = op.get("/api/health").json()
            assert health["controller"]["state"] == "idle"  # nothing tripped
            assert health["estop_url"] == f"http://127.0.0.1:{port + 1}/estop"  # the default: the next port
        assert _compiled(venv) > after_run  # the procedures' kernels compiled in this service
    finally:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=30)
