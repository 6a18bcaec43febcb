"""The swarm status table (pure): rows from statuses and receive times, missing and stale vehicles,
the rich rendering and the JSON form."""

from __future__ import annotations

import io
import json

from rich.console import Console

from shiner_uav.bus.messages import make_status
from shiner_uav.bus.wire import FlightState
from shiner_uav.ground import table as tbl


def _status(sysid, **kw):
    base = dict(mode="GUIDED", armed=True, lat_deg=47.3977, lon_deg=8.5456, alt_amsl_m=500.0, relative_alt_m=12.3,
                battery_pct=76, battery_v=15.2, gps_fix=3, satellites=14, neighbours=2, clock_offset_s=0.02,
                uptime_s=50.0)
    base.update(kw)
    return make_status(sysid, 10, 1.8e9, kw.pop("phase", "swarming"), FlightState.SWARMING, **base)


def _text(table) -> str:
    out = io.StringIO()
    Console(file=out, width=200, color_system=None).print(tbl.render(table, "swarm t"))
    return out.getvalue()


def test_rows_cover_heard_and_expected_vehicles_with_their_freshness():
    statuses = {1: (_status(1), 99.5), 2: (_status(2, failsafe="gps_lost", failsafe_age_s=4.0), 95.0),
                7: (_status(7), 99.9)}
    rows = tbl.rows(statuses, 100.0, expected=[1, 2, 3], vs_ground={1: 0.1, 2: 6.5})
    assert [r.sysid for r in rows] == [1, 2, 3, 7]
    assert [r.state for r in rows] == ["ok", "stale", "missing", "ok"]
    assert rows[3].expected is False and rows[0].expected is True
    assert tbl.missing(rows) == [2, 3]
    assert tbl.summary(rows) == "2 heard: 2 swarming; not heard: 2, 3"
    assert rows[1].vs_ground_s == 6.5 and rows[0].heard_s == 0.5


def test_the_rendered_table_shows_every_column_and_says_who_is_not_heard():
    statuses = {1: (_status(1), 99.5), 2: (_status(2, failsafe="gps_lost", failsafe_age_s=4.0, clock_offset_s=-5.2),
                                           99.0)}
    text = _text(tbl.rows(statuses, 100.0, expected=[1, 2, 3], vs_ground={2: -5.3}))
    for col in tbl.COLUMNS:
        assert col in text
    line1 = next(ln for ln in text.splitlines() if "│     1 │" in ln)
    for cell in ("swarming armed [GUIDED]", "47.397700, 8.545600", "12.3", "76 % 15.2 V", "fix 3, 14 sats",
                 "0.5 s ago", "+0.02 s"):
        assert cell in line1, (cell, line1)
    line2 = next(ln for ln in text.splitlines() if "│     2 │" in ln)
    assert "gps_lost (4.0 s ago)" in line2 and "-5.20 s (-5.3 vs here)" in line2
    line3 = next(ln for ln in text.splitlines() if "│     3 │" in ln)
    assert "not heard" in line3 and "never" in line3


def test_unknown_values_print_as_dashes_and_the_json_carries_every_field():
    st = make_status(4, 0, 1.8e9, "waiting_healthy", FlightState.GROUND)  # nothing known yet
    rows = tbl.rows({4: (st, 10.0)}, 10.0)
    cells = tbl.cells(rows[0])
    assert cells[2] == "-" and cells[3] == "-" and cells[4] == "-" and cells[9] == "-"
    js = json.loads(json.dumps(tbl.to_json(rows, "t", 1.8e9)))
    v = js["vehicles"][0]
    assert v["sysid"] == 4 and v["phase"] == "waiting_healthy" and v["state"] == "ok" and v["lat_deg"] is None
    assert js["missing"] == [] and js["swarm"] == "t"
