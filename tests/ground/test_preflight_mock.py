"""`shiner-uav preflight` against real mock-vehicle processes (a 2 s boot): it passes on the defaults
and fails, naming the item, for each misconfiguration: wrong sysid, GUID_TIMEOUT too long, no sensor,
a companion clock 5 s off, a duplicate sysid on the bus; and the checks the mock can also fail or pass
for real (fence below the layers, no battery monitor, a vehicle still booting, signing both ways, a
reference too far, a live sensor, a neighbour on the bus).

The scenarios run at once (a mock and a preflight each) in a module fixture, so the module costs
about one preflight; each test reads its scenario's checklist."""

from __future__ import annotations

import json
import subprocess
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor

import pytest

from shiner_uav.keys.keyring import Keyring

from .procs import CLI, ORIGIN, ORIGIN_TEXT, Procs, free_udp_block, mock_boot_params

FAR = f"{ORIGIN[0] + 0.1},{ORIGIN[1]},{ORIGIN[2]}"  # ~11 km north
KEY = "a1" * 32


def _scenarios(tmp):
    """name -> (mock flags, preflight flags)."""
    key = tmp / "mavlink.key"
    key.write_text(KEY + "\n")
    light = tmp / "light"
    light.write_text("1.0\n")
    cfg = tmp / "file-sensor.toml"
    text = (__import__("shiner_uav.config", fromlist=["config_dir"]).config_dir() / "agent.toml").read_text()
    cfg.write_text(text.replace('source = "named_value"', f'source = "file"\npath = "{light}"'))
    boot = mock_boot_params()
    return {
        "defaults": (["--sysid", "3", *boot], ["--sysid", "3"]),
        "wrong_sysid": (["--sysid", "2", *boot], ["--sysid", "3", "--wait", "4"]),
        "guid_timeout": (["--sysid", "3", *boot, "--param", "GUID_TIMEOUT=5"], ["--sysid", "3"]),
        "no_sensor": (["--sysid", "3", *boot, "--field", "none"], ["--sysid", "3"]),
        "clock_5s": (["--sysid", "3", *boot], ["--sysid", "3", "--fault-clock-offset-s", "5"]),
        "fence_low": (["--sysid", "3", *boot, "--param", "FENCE_ENABLE=1", "--param", "FENCE_ALT_MAX=20"],
                      ["--sysid", "3"]),
        "no_battery_monitor": (["--sysid", "3", *boot, "--param", "BATT_MONITOR=0"], ["--sysid", "3"]),
        "signed": (["--sysid", "3", *boot, "--signing-key", str(key)], ["--sysid", "3", "--signing-key", str(key)]),
        "unsigned_vehicle": (["--sysid", "3", *boot], ["--sysid", "3", "--signing-key", str(key)]),
        "near_and_live_sensor": (["--sysid", "3", *boot, "--origin", ORIGIN_TEXT],
                                 ["--sysid", "3", "--reference", ORIGIN_TEXT, "--config", str(cfg)]),
        "far": (["--sysid", "3", *boot, "--origin", ORIGIN_TEXT], ["--sysid", "3", "--reference", FAR]),
    }, light


class _Twin(threading.Thread):
    """Another drone on the bus with this vehicle's sysid (its bundle copied) ~220 m away, and sysid 5
    next to it, each putting signed statuses at 2 Hz."""

    def __init__(self, ring: Keyring, swarm: str) -> None:
        super().__init__(daemon=True)
        import zenoh

        from shiner_uav.bus.security import Signer
        from shiner_uav.bus.zenoh_bus import load_zenoh_config

        self.stop = threading.Event()
        self.session = zenoh.open(load_zenoh_config(None)[0])
        self.swarm = swarm
        self.signers = {s: Signer(s, ring.secret_key(s)) for s in (3, 5)}

    def run(self) -> None:
        from shiner_uav.bus.keyexpr import status_key
        from shiner_uav.bus.messages import encode_message, make_status
        from shiner_uav.bus.wire import FlightState

        seq = 0
        while not self.stop.is_set():
            for s, signer in self.signers.items():
                msg = make_status(s, seq, time.time(), "waiting_go", FlightState.GROUND, lat_deg=ORIGIN[0] + 0.002,
                                  lon_deg=ORIGIN[1], alt_amsl_m=ORIGIN[2])
                key = status_key(self.swarm, s)
                self.session.put(key, signer.sign(key, encode_message(msg)))
            seq += 1
            self.stop.wait(0.5)

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=2)
        self.session.close()


def _preflight(port: int, flags: list[str]) -> tuple[int, dict, str]:
    res = subprocess.run([*CLI, "preflight", "--connect", f"udpout:127.0.0.1:{port}", "--measure", "3", "--json",
                          *flags], capture_output=True, text=True, timeout=120)
    try:
        out = json.loads(res.stdout)
    except json.JSONDecodeError:
        pytest.fail(f"preflight {flags}: exit {res.returncode}, stdout {res.stdout!r}, stderr {res.stderr[-1500:]!r}")
    return res.returncode, out, res.stderr


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("preflight")
    scenarios, light = _scenarios(tmp)
    swarm = f"pf-{uuid.uuid4().hex[:8]}"
    ring = Keyring.create(tmp / "keys", swarm, [3, 5])
    bundle = ring.export_bundle(3, tmp / "drone-3")
    scenarios["duplicate_sysid"] = (["--sysid", "3", *mock_boot_params(), "--origin", ORIGIN_TEXT],
                                    ["--sysid", "3", "--keyring", str(bundle.path)])
    procs = Procs()
    twin = _Twin(ring, swarm)
    twin.start()
    stop_light = threading.Event()

    def flicker() -> None:  # a light sensor on the companion that sees a changing light (written atomically)
        k = 0
        tmp_light = light.with_name("light.tmp")
        while not stop_light.is_set():
            k += 1
            tmp_light.write_text(f"{1.0 + 0.25 * (k % 4)}\n")
            tmp_light.replace(light)
            stop_light.wait(0.15)

    threading.Thread(target=flicker, daemon=True).start()
    try:
        # first, alone (the others' start-up would age it): the realistic 40 s cold boot, checked at once
        port = free_udp_block(1, 18900, 19000)
        procs.mock_at(port, 1, "--sysid", "3")
        booting = _preflight(port, ["--sysid", "3", "--wait", "2", "--measure", "2"])
        base = free_udp_block(len(scenarios))
        ports = {}
        for i, (name, (mock_flags, _)) in enumerate(scenarios.items()):
            ports[name] = base + i
            procs.mock_at(base + i, 1, "--quiet", *mock_flags)
        with ThreadPoolExecutor(max_workers=len(scenarios)) as pool:
            futures = {name: pool.submit(_preflight, ports[name], flags) for name, (_, flags) in scenarios.items()}
            yield {"booting": booting, **{name: f.result() for name, f in futures.items()}}
    finally:
        stop_light.set()
        twin.close()
        procs.close()


def _checks(out: dict) -> dict[str, tuple[str, str]]:
    return {c["name"]: (c["verdict"], c["detail"]) for c in out["checks"]}


def _fails(out: dict) -> list[str]:
    return [c["name"] for c in out["checks"] if c["verdict"] == "FAIL"]


def test_preflight_passes_on_the_mock_defaults_with_warnings_an_operator_should_read(results):
    code, out, _ = results["defaults"]
    checks = _checks(out)
    assert code == 0 and out["ok"] and _fails(out) == [], out["verdict"]
    for name in ("heartbeat", "sysid", "armed", "setpoint_timeout", "streams", "gps", "ekf", "prearm", "ceiling",
                 "clock"):
        assert checks[name][0] == "PASS", (name, checks[name])
    # ArduPilot's defaults: no autopilot fence, no battery failsafe action; no reference, no bus, no signing
    assert checks["fence"][0] == "WARN" and "FENCE_ENABLE = 0" in checks["fence"][1]
    assert checks["battery_failsafe"][0] == "WARN"
    assert checks["sensor"][0] == "WARN" and "constant" in checks["sensor"][1]  # a vehicle at rest reads one value
    assert checks["reference"][0] == "WARN" and checks["mavlink_signing"][0] == "WARN"


@pytest.mark.parametrize("scenario,item,needle", [
    ("wrong_sysid", "sysid", "the autopilot on this link is sysid 2, not 3"),
    ("guid_timeout", "setpoint_timeout", "GUID_TIMEOUT = 5 s"),
    ("no_sensor", "sensor", "no NAMED_VALUE_FLOAT 'LIGHT' in 3 s"),
    ("clock_5s", "clock", "the companion's clock is +5.0"),
    ("duplicate_sysid", "duplicate_sysid", "another vehicle on the bus uses sysid 3 (2"),
    ("fence_low", "fence", "FENCE_ALT_MAX = 20 m is below the highest layer (25 m) + 3 m"),
    ("no_battery_monitor", "battery_failsafe", "BATT_MONITOR = 0"),
    ("unsigned_vehicle", "mavlink_signing", "the autopilot's packets are unsigned"),
    ("far", "reference", "km from the reference point"),
])
def test_each_misconfiguration_fails_naming_the_item(results, scenario, item, needle):
    code, out, _ = results[scenario]
    verdict, detail = _checks(out)[item]
    assert code == 1 and not out["ok"]
    assert verdict == "FAIL" and needle in detail, (item, verdict, detail)
    assert item in out["verdict"]  # "NOT READY: fix ..., <item>, ..."
    if scenario not in ("wrong_sysid",):  # a wrong sysid hides the vehicle: the rest cannot pass
        others = [n for n in _fails(out) if n != item]
        assert not others, (scenario, others)


def test_a_vehicle_still_booting_fails_on_gps_ekf_and_prearm(results):
    code, out, _ = results["booting"]
    checks = _checks(out)
    assert code == 1
    assert checks["gps"][0] == "FAIL" and "no 3D fix" in checks["gps"][1]
    assert checks["ekf"][0] == "FAIL" and checks["prearm"][0] == "FAIL"


def test_signing_both_ways_passes(results):
    code, out, _ = results["signed"]
    verdict, detail = _checks(out)["mavlink_signing"]
    assert verdict == "PASS" and detail.startswith("signed both ways with the key from --signing-key")
    assert code == 0


def test_near_the_reference_with_a_live_companion_sensor_passes_both(results):
    code, out, _ = results["near_and_live_sensor"]
    checks = _checks(out)
    assert checks["reference"][0] == "PASS" and "from the reference point" in checks["reference"][1]
    assert checks["sensor"][0] == "PASS" and checks["sensor"][1].startswith("file ")
    assert code == 0


def test_on_a_signed_bus_the_keys_pass_and_a_neighbour_is_heard(results):
    _, out, _ = results["duplicate_sysid"]
    checks = _checks(out)
    assert checks["bus_security"][0] == "PASS" and "drone-3's key" in checks["bus_security"][1]
    assert checks["neighbours"] == ("PASS", "heard sysids 5 (status)")
