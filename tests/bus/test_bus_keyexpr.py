"""The key scheme: one module builds and parses every key; Zenoh-like matching for the memory bus."""

from __future__ import annotations

import pytest

from shiner_uav.bus.errors import WireError
from shiner_uav.bus.keyexpr import (
    BusKey,
    ack_key,
    channel_wildcard,
    cmd_key,
    key_matches,
    own_keys,
    parse_key,
    state_key,
    status_key,
    swarm_wildcard,
)


def test_keys_build_and_parse_back():
    assert state_key("a", 3) == "shiner/a/state/3"
    assert status_key("a", 3) == "shiner/a/status/3"
    assert ack_key("a", 255) == "shiner/a/ack/255"
    assert cmd_key("a", "land") == "shiner/a/cmd/land"
    assert parse_key("shiner/a/status/3") == BusKey("a", "status", sysid=3)
    assert parse_key("shiner/a/cmd/rtl") == BusKey("a", "cmd", kind="rtl")
    assert parse_key("shiner/a/cmd/rtl").sender == "operator"
    assert parse_key("shiner/a/ack/9").sender == 9
    assert own_keys("a", 4) == ("shiner/a/state/4", "shiner/a/status/4", "shiner/a/ack/4")


@pytest.mark.parametrize("key", [
    "shiner/a/cmd/explode", "shiner/a/cmd/", "shiner/a/status/0", "shiner/a/ack/256", "shiner/a/ack/07",
    "shiner/a/pose/3", "shiner/a/cmd/land/now", "shiner//state/3", "x/a/state/3", "", "shiner/a/state/3/x",
])
def test_keys_outside_the_scheme_are_bad_keys(key):
    with pytest.raises(WireError) as info:
        parse_key(key)
    assert info.value.reason == "bad_key"


def test_other_swarm_is_a_bad_key_when_asked():
    with pytest.raises(WireError):
        parse_key("shiner/b/state/3", swarm="a")


def test_builders_refuse_bad_parts():
    for bad in (lambda: cmd_key("a", "explode"), lambda: status_key("a", 0), lambda: ack_key("a/b", 1),
                lambda: channel_wildcard("a", "pose"), lambda: state_key("x" * 65, 1)):
        with pytest.raises(ValueError):
            bad()


def test_key_matching_like_zenoh():
    assert key_matches("shiner/a/state/*", "shiner/a/state/3")
    assert not key_matches("shiner/a/state/*", "shiner/a/status/3")
    assert not key_matches("shiner/a/state/*", "shiner/a/state/3/x")
    assert key_matches(swarm_wildcard("a"), "shiner/a/cmd/go")
    assert key_matches("shiner/**", "shiner")
    assert not key_matches(swarm_wildcard("a"), "shiner/b/cmd/go")
    assert key_matches("shiner/a/**/3", "shiner/a/cell/1/2/state/3")
