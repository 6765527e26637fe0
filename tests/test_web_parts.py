"""The web service's parts on their own (server/web/config_store.py, server/web/run_repository.py):
each works without the rig facade that LabService adds over them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.datadir import StartRefused
from server.runs.stop_document import stop_of
from server.runs.storage import N_COLUMNS, N_EXTRA, RunStore
from server.web.config_store import CONFIG_FILE, ConfigStore
from server.web.errors import Invalid, NotFound
from server.web.run_repository import RunRepository


def test_the_config_store_validates_before_anything_changes_and_refuses_a_bad_file(tmp_path: Path) -> None:
    store = ConfigStore(tmp_path)
    assert store.config.trajectory.frequency_hz == 2.0
    assert store.preview_update({"trajectory": {"frequency_hz": 1.5}}).trajectory.frequency_hz == 1.5
    assert store.config.trajectory.frequency_hz == 2.0  # a preview changes nothing
    with pytest.raises(Invalid) as err:
        store.preview_update({"trajectory": {"frequency_hz": 9}})
    assert "trajectory.frequency_hz" in str(err.value) and not (tmp_path / CONFIG_FILE).exists()
    (tmp_path / CONFIG_FILE).write_text("[trajectory]\nfrequency_hz = 9\n")
    with pytest.raises(StartRefused, match="trajectory.frequency_hz"):
        ConfigStore(tmp_path)


def test_the_run_repository_lists_reads_and_streams_a_stored_run(tmp_path: Path) -> None:
    repo = RunRepository(tmp_path)
    assert repo.list_runs() == [] and repo.store() is None  # no database yet
    writer = RunStore.in_dir(tmp_path)
    run_id = writer.create_run({}, {}, "sim", "running")
    writer.append_chunk(run_id, 0, 0, np.zeros((3, N_COLUMNS)), np.zeros((3, N_EXTRA)))
    writer.add_event(run_id, 0.0, "start", {"ticks": 3})
    writer.end_run(run_id, stop_of("completed", None, 3, 3).as_dict(), {"energy": None})
    writer.close()
    (listed,) = repo.list_runs()
    assert listed["id"] == run_id and listed["ended_by"] == "completed" and listed["stop"]["samples"] == 3
    run = repo.get_run(run_id)
    assert run["samples"] == 3 and [e["kind"] for e in run["events"]] == ["start"]
    csv = b"".join(repo.download(run_id, "csv").body).decode()
    assert csv.startswith("t_s [s],") and len(csv.strip().splitlines()) == 4
    with pytest.raises(NotFound):
        repo.get_run(run_id + 1)
    repo.close_store()
