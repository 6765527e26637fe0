"""The workspace's endpoints on a real `ppam serve` (simulated rig, real SQLite): samples decimated
for display and at full resolution when zoomed, the run review, comparison of two runs and with
the offline simulation, the MCAP export read back with the mcap reader. Expected values come from
the stored samples as the CSV download gives them and from ppam_core.simulate called directly."""

from __future__ import annotations

import csv
import io
import json
import time

import httpx
import numpy as np
import pytest
from mcap.reader import make_reader
from serve_process import AUTH, Served, fresh_service, wait_status

from ppam_core.config import build_config
from ppam_core.records import COL
from ppam_core.simulate import simulate
from server.runs.decimate import minmax
from server.runs.export import csv_column_names

SHORT = {"run": {"duration_s": 2.0}, "energy": {"start_s": 0.5}}


@pytest.fixture(scope="module")
def runs(served: Served) -> dict[str, int]:
    """Two completed runs with different gains, and one stopped by the e-stop."""
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60.0) as c:
        fresh_service(c)
        ids = {}
        for name, extra in (("a", {}), ("b", {"controller": {"kp": 250.0}})):
            ids[name] = c.post("/api/runs", json={**SHORT, **extra}).json()["id"]
            ended = wait_status(c, ids[name], ("done", "aborted", "failed"), 60)
            assert ended["status"] == "done", (ended, c.get(f"/api/runs/{ids[name]}").json().get("events"))
        ids["estopped"] = c.post("/api/runs", json={"run": {"duration_s": 10.0}, "energy": {"start_s": 0.5}}).json()["id"]
        wait_status(c, ids["estopped"], ("running",))
        deadline = time.monotonic() + 30
        while c.get(f"/api/runs/{ids['estopped']}").json()["samples"] < 500 and time.monotonic() < deadline:
            time.sleep(0.1)  # 1 s stored before the e-stop
        c.post("/api/estop")
        assert wait_status(c, ids["estopped"], ("done", "aborted", "failed"), 30)["status"] == "aborted"
        c.post("/api/reset")
    return ids


def stored(api: httpx.Client, run_id: int) -> dict[str, np.ndarray]:
    rows = list(csv.reader(io.StringIO(api.get(f"/api/runs/{run_id}/data.csv").text)))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, i] for i, name in enumerate(csv_column_names(rows[0]))}


def test_minmax_decimation_keeps_each_buckets_extremes_in_the_order_they_occur() -> None:
    rng = np.random.default_rng(7)
    n, max_points = 10_007, 200
    t = np.arange(n) * 0.002
    x = np.cumsum(rng.normal(size=n))
    d = minmax(t, {"x": x}, max_points)
    assert d.decimated and d.samples_in_window == n and d.t_s.size <= max_points
    size = -(-n // (max_points // 2))
    for b, start in enumerate(range(0, n, size)):  # each bucket, by hand
        chunk = x[start:start + size]
        i_lo, i_hi = int(np.argmin(chunk)), int(np.argmax(chunk))
        expected = (chunk[min(i_lo, i_hi)], chunk[max(i_lo, i_hi)])
        assert tuple(d.values["x"][2 * b:2 * b + 2]) == expected
        assert d.t_s[2 * b] == t[start] and d.t_s[2 * b + 1] == t[min(start + size, n) - 1]
    assert d.values["x"].max() == x.max() and d.values["x"].min() == x.min()
    few = minmax(t[:150], {"x": x[:150]}, max_points)
    assert not few.decimated and np.array_equal(few.values["x"], x[:150])


def test_whole_run_is_decimated_without_losing_a_peak_and_a_zoom_is_full_resolution(api, runs) -> None:
    ref = stored(api, runs["a"])
    theta_deg = np.degrees(ref["theta_rad"])
    whole = api.get(f"/api/runs/{runs['a']}/samples", params={"max_points": 200, "channels": "theta_deg,p1_bar"}).json()
    assert whole["decimated"] and whole["samples_in_window"] == ref["t_s"].size
    assert len(whole["t_s"]) <= 200 and set(whole["channels"]) == {"theta_deg", "p1_bar"}
    assert max(whole["channels"]["theta_deg"]) == pytest.approx(theta_deg.max(), abs=1e-9)
    assert min(whole["channels"]["theta_deg"]) == pytest.approx(theta_deg.min(), abs=1e-9)
    assert max(whole["channels"]["p1_bar"]) == pytest.approx(ref["p1_bar"].max(), abs=1e-6)

    zoom = api.get(f"/api/runs/{runs['a']}/samples", params={"t0": 0.5, "t1": 0.9, "max_points": 1000}).json()
    inside = (ref["t_s"] >= 0.5 - 1e-9) & (ref["t_s"] <= 0.9 + 1e-9)
    assert not zoom["decimated"] and zoom["samples_in_window"] == int(inside.sum())
    np.testing.assert_allclose(zoom["t_s"], ref["t_s"][inside], atol=1e-9)
    np.testing.assert_allclose(zoom["channels"]["theta_deg"], theta_deg[inside], atol=1e-6)
    valves = 2.0 * (ref["m2_exhaust_a"][inside] + ref["m2_exhaust_b"][inside])  # an exhaust signal drives 2 valves
    np.testing.assert_array_equal(zoom["channels"]["m2_exhausts"], valves)


def test_samples_refuse_a_bad_window_or_channel_by_name(api, runs) -> None:
    r = api.get(f"/api/runs/{runs['a']}/samples", params={"t0": 1.0, "t1": 0.5})
    assert r.status_code == 422 and "t1" in r.text and "t0" in r.text
    r = api.get(f"/api/runs/{runs['a']}/samples", params={"channels": "theta_deg,volume"})
    assert r.status_code == 422 and "volume" in r.text and "theta_deg" in r.text
    assert api.get(f"/api/runs/{runs['a']}/samples", params={"max_points": 5}).status_code == 422
    assert api.get("/api/runs/999999/samples").status_code == 404


def test_review_gives_outcome_configuration_energy_table_and_events_in_words(api, runs) -> None:
    done = api.get(f"/api/runs/{runs['a']}/review").json()
    run = api.get(f"/api/runs/{runs['a']}").json()
    assert done["outcome"] == "completed" and done["status"] == "done"
    assert done["config"] == run["config"] and "[trajectory]" in done["config_toml"]
    assert done["duration_s"] == pytest.approx(2.0)
    per = run["summary"]["energy"]["per_period"]
    assert [r["label"] for r in done["energy_table"]][0] == "Airflow input (mg)"
    assert done["energy_table"][0]["total"] == pytest.approx(per["air_in_mg"]["total"])
    assert done["energy_table"][5]["muscle2"] == pytest.approx(per["valve_out_ms"]["muscle2"])
    assert any(e["text"].startswith("run started") for e in done["events"])
    assert not any("{" in e["text"] for e in done["events"])

    aborted = api.get(f"/api/runs/{runs['estopped']}/review").json()
    assert aborted["outcome"].startswith("aborted (")
    assert "emergency stop" in aborted["outcome"] or "estop" in aborted["outcome"]
    trips = [e for e in aborted["events"] if e["category"] == "trip"]
    assert trips and all(e["t_s"] is not None for e in trips)


def test_compare_with_simulation_matches_an_independent_simulation_of_the_stored_config(api, runs) -> None:
    run = api.get(f"/api/runs/{runs['a']}").json()
    assert api.get(f"/api/runs/{runs['a']}/compare-simulation").status_code == 401  # expensive: logged in only
    cmp = api.get(f"/api/runs/{runs['a']}/compare-simulation", params={"max_points": 20000}, headers=AUTH).json()
    sim = simulate(build_config(run["config"]))
    ref = stored(api, runs["a"])
    n = min(ref["t_s"].size, sim.records.shape[0])
    diff = np.degrees(ref["theta_rad"][:n] - sim.records[:n, COL["theta_rad"]])
    assert cmp["differences"]["ticks_compared"] == n
    assert cmp["differences"]["angle_deg"]["rms"] == pytest.approx(float(np.sqrt(np.mean(diff**2))), rel=1e-6, abs=1e-9)
    assert cmp["differences"]["angle_deg"]["max_abs"] == pytest.approx(float(np.abs(diff).max()), rel=1e-6, abs=1e-9)
    rows = {r["quantity"]: r for r in cmp["energy"]}
    sim_per = sim.energy.as_dict()["per_period"]
    for q in ("air_in_mg", "exergy_in_j", "valve_in_ms", "valve_out_ms"):
        assert rows[q]["b"]["total"] == pytest.approx(sim_per[q]["total"])
        assert rows[q]["a"]["total"] == pytest.approx(run["summary"]["energy"]["per_period"][q]["total"])
        assert rows[q]["difference_total"] == pytest.approx(rows[q]["a"]["total"] - rows[q]["b"]["total"])
    overlay = cmp["overlay"]
    assert not overlay["decimated"]
    np.testing.assert_allclose(overlay["channels"]["theta_deg"], np.degrees(sim.records[:, COL["theta_rad"]]), atol=1e-9)


def test_two_runs_compare_side_by_side(api, runs) -> None:
    assert api.get(f"/api/runs/{runs['a']}/compare/{runs['b']}").status_code == 401
    cmp = api.get(f"/api/runs/{runs['a']}/compare/{runs['b']}", headers=AUTH).json()
    a, b = stored(api, runs["a"]), stored(api, runs["b"])
    diff = np.degrees(a["theta_rad"] - b["theta_rad"])
    assert cmp["differences"]["angle_deg"]["rms"] == pytest.approx(float(np.sqrt(np.mean(diff**2))), rel=1e-6)
    assert cmp["differences"]["angle_deg"]["rms"] > 0  # kp 400 against kp 250
    sb = api.get(f"/api/runs/{runs['b']}").json()["summary"]["energy"]["per_period"]
    assert cmp["energy"][2]["b"]["total"] == pytest.approx(sb["exergy_in_j"]["total"])


def test_mcap_has_a_channel_per_signal_group_and_the_events_as_log_messages(api, runs) -> None:
    r = api.get(f"/api/runs/{runs['estopped']}/data.mcap")
    assert r.status_code == 200 and r.content.startswith(b"\x89MCAP0\r\n")
    ref = stored(api, runs["estopped"])
    reader = make_reader(io.BytesIO(r.content))
    summary = reader.get_summary()
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {"/angle", "/pressures", "/valves", "/p_s", "/torques", "/events"}
    for topic, ch in topics.items():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
        json.loads(schema.data)
        if topic != "/events":
            assert summary.statistics.channel_message_counts[ch.id] == ref["t_s"].size
    angle = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/angle"])]
    np.testing.assert_allclose([a["theta_deg"] for a in angle], np.degrees(ref["theta_rad"]), atol=1e-6)
    valves = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/valves"])]
    assert [v["m1_inlet_a"] for v in valves] == ref["m1_inlet_a"].astype(int).tolist()
    logs = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/events"])]
    assert any(lg["message"].startswith("run started") for lg in logs)
    trip = [lg for lg in logs if lg["message"].startswith("trip:")]
    assert trip and trip[0]["level"] == 4
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert "[controller]" in meta["config"]["toml"] and meta["run"]["status"] == "aborted"


def test_live_window_holds_the_last_run(api, runs) -> None:
    w = api.get("/api/telemetry/window").json()
    assert w["run_id"] == runs["estopped"]
    assert len(w["t_s"]) == len(w["channels"]["theta_deg"]) > 0
    assert set(w["channels"]) >= {"theta_des_deg", "p1_bar", "m1_inlets", "ps_nm"}
