"""A non-editable install is self-contained (issue 14): `pip install .` into a fresh environment,
then `ppam serve` from a directory that is not the checkout serves the login page and the
dashboard, with its data in $PPAM_DATA."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import httpx
from serve_process import free_port

ROOT = Path(__file__).resolve().parents[1]
STARTUP_S = 120.0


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


def test_a_non_editable_install_serves_the_login_page_and_the_dashboard_from_ppam_data(tmp_path: Path) -> None:
    venv = _install_wheel(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    data = tmp_path / "lab-data"
    env = {k: v for k, v in os.environ.items() if k not in ("PPAM_TOKEN", "PYTHONPATH")}
    env["PPAM_DATA"] = str(data)
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import server.web.app as a; print(a.__file__)"],
                           check=True, capture_output=True, text=True, cwd=elsewhere, env=env).stdout.strip()
    assert where.startswith(str(venv)), where  # the installed copy, not the checkout

    port = free_port()
    log = (tmp_path / "serve.log").open("w")
    proc = subprocess.Popen([str(venv / "bin" / "ppam"), "serve", "--port", str(port)], cwd=elsewhere, env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + STARTUP_S
        page = None
        while page is None and time.monotonic() < deadline:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            try:
                page = httpx.get(url + "/login", timeout=2.0)
            except httpx.HTTPError:
                time.sleep(0.25)
        assert page is not None and page.status_code == 200
        assert "token" in page.text.lower()
        token = (data / "token").read_text().strip()  # generated into $PPAM_DATA, not ./data
        assert not (elsewhere / "data").exists()
        with httpx.Client(base_url=url, timeout=30.0) as client:
            assert client.post("/login", data={"token": token, "name": "installer"}).status_code in (200, 303)
            dashboard = client.get("/")
            assert dashboard.status_code == 200
            assert "<html" in dashboard.text.lower() and "viser" in dashboard.text.lower()
    finally:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=30)
