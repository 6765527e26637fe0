"""The interlock latch's file (server/control/latch.py): its space reserved once, every save and
clear written in place over it, anything unreadable read as a latch."""

from __future__ import annotations

import json
from pathlib import Path

from hardware.interlock import TripRecord
from server.control.latch import LATCH_BYTES, clear_latch, latch_path, load_latch, reserve_latch, save_latch

ESTOP = TripRecord("estop", {"source": "api-token"}, 1700000000.5)


def test_a_latch_is_saved_cleared_and_loaded_in_place_in_a_file_of_constant_size(tmp_path: Path) -> None:
    path = latch_path(tmp_path)
    reserve_latch(tmp_path)
    inode = path.stat().st_ino
    assert path.stat().st_size == LATCH_BYTES and path.stat().st_blocks * 512 >= LATCH_BYTES
    assert load_latch(tmp_path) is None

    save_latch(tmp_path, ESTOP, run_id=3)
    assert load_latch(tmp_path) == {"reason": "estop", "detail": {"source": "api-token"},
                                    "wall_time_s": 1700000000.5, "run_id": 3}
    clear_latch(tmp_path)
    assert load_latch(tmp_path) is None
    assert json.loads(path.read_text()) == {"latched": False}

    reserve_latch(tmp_path)  # the next service's start
    assert load_latch(tmp_path) is None
    save_latch(tmp_path, TripRecord("overpressure", {"muscle": 1}), run_id=None)
    reserve_latch(tmp_path)
    assert load_latch(tmp_path)["reason"] == "overpressure"
    assert path.stat().st_size == LATCH_BYTES and path.stat().st_ino == inode  # never replaced
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file


def test_a_trip_detail_too_long_for_the_reserved_bytes_still_stores_its_cause(tmp_path: Path) -> None:
    reserve_latch(tmp_path)
    save_latch(tmp_path, TripRecord("storage_error", {"error": "x" * LATCH_BYTES}), run_id=4)
    stored = load_latch(tmp_path)
    assert stored["reason"] == "storage_error" and stored["run_id"] == 4
    assert latch_path(tmp_path).stat().st_size == LATCH_BYTES


def test_an_unparsable_latch_file_is_read_as_a_latch(tmp_path: Path) -> None:
    path = latch_path(tmp_path)
    reserve_latch(tmp_path)
    save_latch(tmp_path, ESTOP, run_id=None)
    latched = path.read_bytes()
    clear_latch(tmp_path)
    path.write_bytes(path.read_bytes()[:16] + latched[16:])  # a clear cut short by a power cut
    assert load_latch(tmp_path)["reason"] == "latch_unreadable"
    for garbage in (b"{not json", b'["estop"]', b'{"detail": {}}', b"\xff\xfe"):
        path.write_bytes(garbage)
        stored = load_latch(tmp_path)
        assert stored["reason"] == "latch_unreadable" and str(path) in stored["detail"]["error"], garbage


def test_an_older_unpadded_latch_file_is_kept_by_the_reservation(tmp_path: Path) -> None:
    path = latch_path(tmp_path)
    path.write_text(json.dumps({"reason": "estop", "detail": {"source": "operator"}, "wall_time_s": 5.0,
                                "pid": 1, "run_id": 2}, indent=1) + "\n")
    reserve_latch(tmp_path)
    assert path.stat().st_size == LATCH_BYTES
    assert load_latch(tmp_path) == {"reason": "estop", "detail": {"source": "operator"}, "wall_time_s": 5.0,
                                    "run_id": 2}
    clear_latch(tmp_path)
    assert load_latch(tmp_path) is None and path.stat().st_size == LATCH_BYTES
