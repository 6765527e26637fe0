"""Deployment files. There is no Docker engine here: we check that docker-compose.yml
and the Dockerfile parse and name what the service needs, and that the image's command works
outside Docker."""

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml
from serve_process import free_port

ROOT = Path(__file__).resolve().parents[1]


def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def dockerfile_cmd() -> list[str]:
    lines = [ln for ln in (ROOT / "Dockerfile").read_text().splitlines() if ln.startswith("CMD ")]
    assert len(lines) == 1
    return json.loads(lines[0][4:])


def test_compose_service_runs_the_simulated_rig_with_data_volume_port_and_token():
    svc = compose()["services"]["ppam"]
    assert svc["build"] == "."
    assert svc["command"][:4] == ["ppam", "serve", "--backend", "sim"]
    assert "--data" in svc["command"] and svc["command"][svc["command"].index("--data") + 1] == "/data"
    assert any(v.endswith(":/data") for v in svc["volumes"])
    assert any(p.endswith(":8000") for p in svc["ports"])
    assert "PPAM_TOKEN" in svc["environment"] and "?" in svc["environment"]["PPAM_TOKEN"]  # required
    assert "profiles" not in svc  # the default service


def test_cluster_profile_has_a_scheduler_and_two_workers():
    services = compose()["services"]
    cluster = {name: s for name, s in services.items() if "cluster" in s.get("profiles", [])}
    schedulers = [s for s in cluster.values() if s["command"][:2] == ["dask", "scheduler"]]
    workers = [s for s in cluster.values() if s["command"][:2] == ["dask", "worker"]]
    assert len(schedulers) == 1 and len(workers) == 2
    port = schedulers[0]["command"][schedulers[0]["command"].index("--port") + 1]
    assert all(w["command"][2] == f"tcp://dask-scheduler:{port}" for w in workers)
    assert "dask-scheduler" in services


def test_dockerfile_installs_the_cluster_extra_and_exposes_the_port():
    text = (ROOT / "Dockerfile").read_text()
    assert 'pip install ".[cluster]"' in text  # not editable: the web assets are package data
    assert "EXPOSE 8000" in text and 'VOLUME ["/data"]' in text
    for folder in ("ppam_core", "hardware", "server"):
        assert f"COPY {folder} ./{folder}" in text
        assert (ROOT / folder).is_dir()
    assert dockerfile_cmd() == compose()["services"]["ppam"]["command"]


def _image_command(port: int, data_dir: Path) -> list[str]:
    cmd = dockerfile_cmd()
    cmd[cmd.index("--port") + 1] = str(port)
    cmd[cmd.index("--data") + 1] = str(data_dir)
    assert cmd[0] == "ppam"
    return [str(Path(sys.executable).with_name("ppam")), *cmd[1:]]


def test_image_command_refuses_to_start_without_a_token(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PPAM_TOKEN"}
    proc = subprocess.run(_image_command(free_port(), tmp_path), env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert "PPAM_TOKEN" in proc.stderr + proc.stdout


def test_image_command_serves_health_outside_docker(tmp_path):
    port = free_port()
    env = dict(os.environ, PPAM_TOKEN="deploy-test-token-0123456789")
    cmd = _image_command(port, tmp_path)
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 90
        health = None
        while time.monotonic() < deadline:
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).json()
                break
            except httpx.HTTPError:
                if proc.poll() is not None:
                    pytest.fail(f"{shlex.join(cmd)} exited: {proc.stdout.read()}")
                time.sleep(0.3)
        assert health is not None, "service did not answer"
        assert health["backend"] == "sim"
        assert isinstance(health["controller_pid"], int)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
