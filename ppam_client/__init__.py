"""A Python client of a running `ppam serve`, for scripts and notebooks (docs/series.md).

    from ppam_client import Lab

    lab = Lab("http://127.0.0.1:8765")            # the token from $PPAM_TOKEN, or token="..."
    run = lab.run({"trajectory": {"frequency_hz": 1.75}, "run": {"duration_s": 6}})
    run.summary["energy"]["per_period"]["exergy_in_j"]["total"]
    data = run.data()                              # numpy record array: data["t_s"], data["theta_rad"], ...
    series = lab.series(kind="tune", tune={"controller.ps_nm": [6, 52]}, config={"trajectory": {"frequency_hz": 1.75}})
    series.optimum["values"]["controller.ps_nm"]
    lab.estop()                                    # through the rig process's own listener when it is known

Every error the service answers is raised as LabError with its message (which names the key and
its range for a bad value). Control calls take the control lease for this client first.
"""

from __future__ import annotations

import io
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import httpx
import numpy as np

TERMINAL_RUN = ("done", "aborted", "failed")
TERMINAL_SERIES = ("done", "stopped", "cancelled", "failed")
DOWNLOADS = {"csv": "data.csv", "mat": "data.mat", "mcap": "data.mcap", "pdf": "report.pdf", "zip": "data.zip"}


class LabError(RuntimeError):
    """What the service refused, with its HTTP status and its own words."""

    def __init__(self, status: int, message: str):
        self.status = status
        self.message = message
        super().__init__(f"{status}: {message}")


def _message(r: httpx.Response) -> str:
    try:
        detail = r.json().get("detail", r.text)
    except ValueError:
        return r.text
    return "; ".join(map(str, detail)) if isinstance(detail, list) else str(detail)


class Lab:
    """One service: `url` as printed by `ppam serve`, `token` the operator token."""

    def __init__(self, url: str = "http://127.0.0.1:8765", token: str | None = None, timeout_s: float = 30.0,
                 name: str = "script"):
        self.url = url.rstrip("/")
        self.token = token if token is not None else os.environ.get("PPAM_TOKEN")
        if not self.token:
            raise LabError(401, "no operator token: pass token=... or set PPAM_TOKEN (it is in the data directory's "
                                "'token' file)")
        self.name = name
        self._http = httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {self.token}"},
                                  timeout=timeout_s)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- plumbing -----------------------------------------------------------------------------------
    def _request(self, method: str, path: str, **kw: Any) -> httpx.Response:
        r = self._http.request(method, path, **kw)
        if r.status_code >= 400:
            raise LabError(r.status_code, _message(r))
        return r

    def _json(self, method: str, path: str, **kw: Any) -> Any:
        return self._request(method, path, **kw).json()

    def take_control(self, force: bool = False) -> dict:
        """The control lease for this client (`force` takes it over from whoever holds it)."""
        return self._json("POST", "/api/lease", json={"force": force})

    # -- reading ----------------------------------------------------------------------------------
    def health(self) -> dict:
        return self._json("GET", "/api/health")

    def config(self) -> dict:
        return self._json("GET", "/api/config")

    def runs(self, limit: int = 100) -> list[Run]:
        return [Run(self, r["id"], r) for r in self._json("GET", "/api/runs", params={"limit": limit})]

    def get_run(self, run_id: int) -> Run:
        return Run(self, run_id, self._json("GET", f"/api/runs/{run_id}"))

    def series_list(self, limit: int = 100) -> list[Series]:
        return [Series(self, s["series_id"], s) for s in self._json("GET", "/api/series", params={"limit": limit})]

    def get_series(self, series_id: int) -> Series:
        return Series(self, series_id, self._json("GET", f"/api/series/{series_id}"))

    # -- control ----------------------------------------------------------------------------------
    def run(self, config: dict | None = None, wait: bool = True, timeout_s: float | None = None) -> Run:
        """Start a run with `config` (partial, over the service's configuration); by default wait
        for it to end (a trip ends it `aborted`: see run.events)."""
        self.take_control()
        run_id = self._json("POST", "/api/runs", json=config or {})["id"]
        run = self.get_run(run_id)
        return run.wait(timeout_s) if wait else run

    def series(self, kind: str = "grid", wait: bool = True, timeout_s: float | None = None, **plan: Any) -> Series:
        """Start a series (the body of POST /api/series: grid=, repeat=, tune=, objective=,
        tracking_max_deg=, config=, rest_s=, settle_deg=); by default wait for it to end."""
        self.take_control()
        doc = self._json("POST", "/api/series", json={"kind": kind, **plan})
        series = Series(self, doc["id"], doc)
        return series.wait(timeout_s) if wait else series

    def estop(self) -> dict:
        """Latch the safe state. Through the rig process's listener (it answers with the web
        process frozen or flooded) when health names it, else through the API."""
        try:
            url = self._http.get("/api/health", timeout=2.0).json().get("estop_url")
        except (httpx.HTTPError, ValueError):
            url = None
        if url:
            try:
                r = httpx.post(url, headers={"Authorization": f"Bearer {self.token}"}, timeout=5.0)
                if r.status_code == 200:
                    return r.json()
            except httpx.HTTPError:
                pass
        return self._json("POST", "/api/estop")

    def reset(self) -> dict:
        self.take_control()
        return self._json("POST", "/api/reset")


@dataclass
class _Stored:
    """A run or a series as the service last described it; `refresh()` asks again."""

    lab: Lab
    id: int
    doc: dict
    _path: ClassVar[str] = ""  # the resource, e.g. "/api/runs"
    _terminal: ClassVar[tuple[str, ...]] = ()
    _poll_s: ClassVar[float] = 0.5

    @property
    def status(self) -> str:
        return self.doc["status"]

    def refresh(self) -> Any:
        self.doc = self.lab._json("GET", f"{self._path}/{self.id}")
        return self

    def wait(self, timeout_s: float | None = None) -> Any:
        """Until it has ended (or TimeoutError after `timeout_s`)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.refresh().status not in self._terminal:
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"{self._path.rsplit('/', 1)[-1]} {self.id} still {self.status} after {timeout_s} s")
            time.sleep(self._poll_s)
        return self


@dataclass
class Run(_Stored):
    _path = "/api/runs"
    _terminal = TERMINAL_RUN
    _poll_s = 0.2

    @property
    def summary(self) -> dict | None:
        return self.doc.get("summary")

    @property
    def events(self) -> list[dict]:
        return self.doc.get("events", [])

    def stop(self) -> None:
        self.lab.take_control()
        self.lab._json("POST", f"/api/runs/{self.id}/stop")

    def download(self, kind: str = "csv", path: Path | str | None = None) -> bytes:
        """The run's csv, mat, mcap, zip or pdf; written to `path` when given."""
        if kind not in DOWNLOADS:
            raise ValueError(f"download kind '{kind}' not in {tuple(DOWNLOADS)}")
        content = self.lab._request("GET", f"/api/runs/{self.id}/{DOWNLOADS[kind]}").content
        if path is not None:
            Path(path).write_bytes(content)
        return content

    def data(self) -> np.recarray:
        """Every sample as a numpy record array, one field per CSV column (its name without the unit)."""
        text = self.download("csv").decode()
        header, _, body = text.partition("\n")
        names = [h.split(" [")[0].strip() for h in header.split(",")]
        values = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2) if body.strip() else np.empty((0, len(names)))
        return np.rec.fromarrays([values[:, i] for i in range(len(names))], names=names)

    def dataframe(self) -> Any:
        """The samples as a pandas DataFrame (pandas is not a dependency: ImportError without it)."""
        import pandas as pd

        return pd.DataFrame(self.data())


@dataclass
class Series(_Stored):
    _path = "/api/series"
    _terminal = TERMINAL_SERIES

    @property
    def optimum(self) -> dict | None:
        return self.doc.get("optimum")

    @property
    def progress(self) -> dict:
        return self.doc["progress"]

    def runs(self) -> list[Run]:
        return [self.lab.get_run(r["run_id"]) for r in self.doc["runs"]]

    def cancel(self) -> None:
        self.lab.take_control()
        self.lab._json("POST", f"/api/series/{self.id}/cancel")

    def resume(self, wait: bool = True, timeout_s: float | None = None) -> Series:
        self.lab.take_control()
        self.lab._json("POST", f"/api/series/{self.id}/resume")
        return self.wait(timeout_s) if wait else self.refresh()

    def result(self) -> dict:
        """The objective against the varied key per fixed point, with the offline curves."""
        return self.lab._json("GET", f"/api/series/{self.id}/result.json")

    def result_file(self, kind: str = "png", path: Path | str | None = None) -> bytes:
        content = self.lab._request("GET", f"/api/series/{self.id}/result.{kind}").content
        if path is not None:
            Path(path).write_bytes(content)
        return content
