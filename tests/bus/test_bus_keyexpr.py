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


def test_cell_keys_parse_to_the_same_buskey_as_scheme_1():
    from shiner_uav.bus.keyexpr import (KEY_SCHEME, all_state_wildcards, cell_state_key, cell_wildcard,
                                        own_key_exprs)

    assert KEY_SCHEME == 2
    key = cell_state_key("a", 3, -12, 7)
    assert key == "shiner/a/cell/3/-12/state/7"
    parsed = parse_key(key, swarm="a")
    assert parsed == parse_key("shiner/a/state/7") == BusKey("a", "state", sysid=7)
    assert parsed.cell == (3, -12) and parse_key("shiner/a/state/7").cell is None
    assert parsed.logical == "shiner/a/state/7" == parse_key("shiner/a/state/7").logical
    assert parse_key("shiner/a/cmd/go").logical == "shiner/a/cmd/go"
    assert key_matches(cell_wildcard("a", 3, -12), key) and not key_matches(cell_wildcard("a", 3, 12), key)
    assert all(key_matches(w, k) for w, k in zip(all_state_wildcards("a"), ("shiner/a/state/7", key)))
    assert not key_matches(all_state_wildcards("a")[0], key)  # the two schemes never overlap
    assert own_key_exprs("a", 4)[3] == "shiner/a/cell/*/*/state/4"
    assert key_matches(own_key_exprs("a", 4)[3], cell_state_key("a", -1, 0, 4))
    assert not key_matches(own_key_exprs("a", 4)[3], cell_state_key("a", -1, 0, 5))


@pytest.mark.parametrize("key", [
    "shiner/a/cell/-0/1/state/3", "shiner/a/cell/01/1/state/3", "shiner/a/cell/+1/1/state/3",
    "shiner/a/cell/1/1000001/state/3", "shiner/a/cell/1/1/status/3", "shiner/a/cell/1/1/state/0",
    "shiner/a/cell/1/1/state/03", "shiner/a/cells/1/1/state/3", "shiner/a/cell/1/x/state/3",
    "shiner/a/cell/1/1/cmd/go", "shiner/a/cell/1/state/3",
])
def test_bad_cell_keys_are_bad_keys(key):
    with pytest.raises(WireError) as info:
        parse_key(key)
    assert info.value.reason == "bad_key"


def test_cell_builders_refuse_bad_indices():
    from shiner_uav.bus.keyexpr import cell_state_key, cell_wildcard

    for bad in (lambda: cell_state_key("a", 1.5, 0, 1), lambda: cell_wildcard("a", 0, 2_000_000),
                lambda: cell_state_key("a", True, 0, 1), lambda: cell_state_key("a", 0, 0, 256)):
        with pytest.raises(ValueError):
            bad()
