"""On the ground, before take-off, with real `shiner-uav agent` and `mock-vehicle` processes
(processes.py): a signed MAVLink link from the command line, and the hard limits refusing in one line."""

from __future__ import annotations

import signal
import uuid

import pytest

from .processes import _config, free_ports, needs_mock, procs  # noqa: F401 (procs is a fixture)

pytestmark = needs_mock


def test_signed_link_from_the_command_line_reaches_a_signed_mock(procs, tmp_path):
    from pymavlink import mavutil

    port = free_ports(1, 17700, 17900)
    key = tmp_path / "mavlink.key"
    key.write_text("a1" * 32 + "\n")
    procs.mock(port, tmp_path, extra=("--signing-key", str(key)))
    cfg = _config(tmp_path)
    agent = procs.agent(1, port, cfg, f"it-{uuid.uuid4().hex[:8]}", tmp_path / "rec", "--signing-key", str(key),
                        "--go", "operator")
    agent.wait_for(lambda ev: "waiting_go" in [e.get("phase") for e in ev], 45)  # healthy: streams came
    agent.proc.send_signal(signal.SIGTERM)
    assert agent.wait(20) == 0
    assert agent.of("exit")[-1]["reason"] == "SIGTERM before take-off"
    log = mavutil.mavlink_connection(str(tmp_path / "rec" / "sysid-1.tlog"), robust_parsing=True)
    ours = []
    while (msg := log.recv_match(type=["HEARTBEAT", "COMMAND_LONG"])) is not None:
        if msg.get_srcComponent() == 191:
            ours.append(msg)
    assert ours and all(m.get_header().incompat_flags & 0x01 for m in ours)  # everything the agent sent was signed


@pytest.mark.parametrize("sections,needle", [
    ({"reference": {"lat_deg": -35.27, "lon_deg": 149.1652, "alt_m": 584.0}, "fence": {"kind": "none"}},
     "from the reference point"),  # ~10 km north of the mock's origin
    ({"hard_limits": {"ceiling_m": 3.5}}, "is above the ceiling"),  # sysid 1's layer is 3 m: sysid 2's 4 m
    ({"fence": {"kind": "circle", "center_ne_m": [500.0, 0.0], "radius_m": 100.0}}, "outside the fence"),
], ids=["far", "ceiling", "fence"])
def test_hard_limits_refuse_before_arming_on_the_mock_in_one_line(procs, tmp_path, sections, needle):
    port = free_ports(2, 17700, 17900)
    procs.mock(port, tmp_path, count=2, layout=[[0.0, 0.0], [8.0, 0.0]])
    cfg = _config(tmp_path, **sections)
    agent = procs.agent(2, port + 1, cfg, f"it-{uuid.uuid4().hex[:8]}", tmp_path / "rec", "--steps", "5")
    assert agent.wait(60) == 6, (agent.phases(), agent.of("exit"))
    reason = agent.of("exit")[-1]["reason"]
    assert needle in reason and "\n" not in reason, reason
    assert not {"arming", "takeoff", "swarming"} & set(agent.phases())  # refused before it took control
