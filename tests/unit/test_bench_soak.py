"""benchmarks/soak.py's CPU-per-sim-second summary on synthetic samples."""

from __future__ import annotations

from benchmarks.soak import cpu_per_sim_s


def test_flat_cpu_rate_gives_ratio_one_and_growth_shows():
    flat = [(t, 0.5 * t) for t in range(0, 3600, 10)]
    r = cpu_per_sim_s(flat)
    assert r is not None and abs(r["first"] - 0.5) < 1e-9 and r["last_over_first"] == 1.0
    assert len(r["windows"]) == 10 and r["basis"] == "first and last third"
    # CPU per sim second growing with sim time (a leak of work): the last third costs more.
    growing = [(t, 0.5 * t + 1e-4 * t * t) for t in range(0, 3600, 10)]
    g = cpu_per_sim_s(growing)
    assert g is not None and g["last_over_first"] > 1.5
    assert cpu_per_sim_s([(0.0, 0.0), (1.0, 1.0)]) is None  # too short to say


def test_a_long_run_compares_its_first_and_last_hour():
    # CPU per sim-s 0.5 for three hours, then 0.6 in the last 20 minutes: the last hour
    # (1190 s of it at 0.6) shows it, diluted over the hour: 1.066.
    pts = [(t, 0.5 * t if t < 10800 else 5400 + 0.6 * (t - 10800)) for t in range(0, 12000, 10)]
    r = cpu_per_sim_s(pts)
    assert r is not None and r["basis"] == "first and last hour" and r["part_sim_s"] == 3600.0
    assert abs(r["first"] - 0.5) < 1e-6 and 1.06 < r["last_over_first"] < 1.07


def test_rss_table_and_db_retention(tmp_path):
    import json
    import sqlite3

    from benchmarks.soak import db_retention, series_table

    rows = series_table([(float(t), 100.0 + t / 60) for t in range(0, 601, 5)], rows=5)
    assert [r[0] for r in rows] == [0.0, 150.0, 300.0, 450.0, 600.0] and rows[-1][1] == 110.0
    db = tmp_path / "registry.sqlite"
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE hazards (ord INTEGER PRIMARY KEY, hazard_id TEXT, body TEXT)")
    con.execute("CREATE TABLE tracks (robot_id TEXT, alert_id TEXT)")
    for i, (state, last) in enumerate(
        [("confirmed", 10.0), ("cleared", 100.0), ("cleared", 9000.0)]
    ):
        body = {"hazard_id": f"h{i}", "state": state, "last_seen_t_s": last}
        con.execute("INSERT INTO hazards VALUES (?, ?, ?)", (i, f"h{i}", json.dumps(body)))
    con.commit()
    con.close()
    r = db_retention(db, end_t_s=9500.0)  # 3600 s retention: the one cleared at 100 s is late
    assert r["hazards"] == 3 and r["cleared"] == 2 and r["cleared_beyond_retention"] == 1
    assert r["within"] is False
    assert db_retention(db, end_t_s=3000.0)["within"] is True
