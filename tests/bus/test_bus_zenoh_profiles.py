"""The shipped Zenoh profiles on loopback (peer-static, client through a router, every one parses) and
clear one-line errors for a profile or config that cannot work."""

from __future__ import annotations

import asyncio

import pytest

from shiner_uav.bus import BusError
from shiner_uav.bus.zenoh_bus import ZenohBus, resolve_zenoh_config

import zenoh  # noqa: E402  (a dependency: missing means a broken install, not a skip)

from .zenoh_helpers import TIMEOUT_S, ZENOH_DIR, exchange, free_port, patched_profile, unique_swarm


def test_peer_static_profile_connects_explicit_endpoints(tmp_path):
    port = free_port()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    listener = patched_profile(tmp_path / "a", "peer-static", {
        '"tcp/0.0.0.0:7447"': f'"tcp/127.0.0.1:{port}"',
        '["tcp/10.0.0.12:7447", "tcp/10.0.0.13:7447"]': "[]",
    })
    connector = patched_profile(tmp_path / "b", "peer-static", {
        '"tcp/0.0.0.0:7447"': '"tcp/127.0.0.1:0"',
        '["tcp/10.0.0.12:7447", "tcp/10.0.0.13:7447"]': f'["tcp/127.0.0.1:{port}"]',
    })

    async def main():
        swarm = unique_swarm()
        # the connecting side starts first: the missing peer is retried in the background
        b = ZenohBus(swarm, 2, connector)
        await asyncio.sleep(0.2)
        a = ZenohBus(swarm, 1, listener)
        try:
            await exchange([a, b], timeout_s=TIMEOUT_S + 4)
        finally:
            a.close()
            b.close()

    asyncio.run(main())


def test_client_profile_goes_through_a_router(tmp_path):
    port = free_port()
    router_cfg = zenoh.Config.from_json5(
        f'{{mode: "router", listen: {{endpoints: ["tcp/127.0.0.1:{port}"]}},'
        ' scouting: {multicast: {enabled: false}, gossip: {enabled: false}}}'
    )
    router = zenoh.open(router_cfg)
    client = patched_profile(tmp_path, "client", {"tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{port}"})

    async def main():
        swarm = unique_swarm()
        a, b = ZenohBus(swarm, 1, client), ZenohBus(swarm, 2, client)
        try:
            assert a.connected_zids() == [str(router.zid())]
            await exchange([a, b])
        finally:
            a.close()
            b.close()

    try:
        asyncio.run(main())
    finally:
        router.close()


def test_client_without_router_is_a_clear_error(tmp_path):
    client = patched_profile(tmp_path, "client", {"tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{free_port()}"})

    async def main():
        with pytest.raises(BusError, match=f"cannot open a Zenoh session with {client}") as info:
            ZenohBus(unique_swarm(), 1, client)
        assert "\n" not in str(info.value)

    asyncio.run(main())


def test_malformed_config_names_the_file(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "peer", listen: { endpoints: [ "tcp/127.0.0.1:0" ] \n')
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{ mode: "flying" }')

    async def main():
        for path in (bad, wrong):
            with pytest.raises(BusError, match=f"{path}: malformed Zenoh config") as info:
                ZenohBus(unique_swarm(), 1, path)
            assert "\n" not in str(info.value) and ".rs:" not in str(info.value)
        with pytest.raises(BusError, match="not found"):
            ZenohBus(unique_swarm(), 1, tmp_path / "missing.json5")
        with pytest.raises(BusError, match="unknown Zenoh profile 'nope'"):
            ZenohBus(unique_swarm(), 1, "nope")

    asyncio.run(main())


def test_unbindable_listen_endpoint_is_a_clear_error(tmp_path):
    cfg = patched_profile(tmp_path, "peer", {"tcp/[::]:0": "tcp/203.0.113.254:1"})

    async def main():
        with pytest.raises(BusError, match=f"cannot open a Zenoh session with {cfg}"):
            ZenohBus(unique_swarm(), 1, cfg)

    asyncio.run(main())


def test_named_profiles_resolve():
    for name in ("peer", "peer-static", "client"):
        path = resolve_zenoh_config(name)
        assert path == ZENOH_DIR / f"{name}.json5"
        zenoh.Config.from_file(str(path))  # every shipped profile parses
    assert resolve_zenoh_config(None) == ZENOH_DIR / "peer.json5"
