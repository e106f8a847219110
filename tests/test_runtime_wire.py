"""Message formats (agentnet.wire): round trips and every way inbound data can be wrong."""

import msgpack
import pytest

from agentnet import wire
from agentnet.wire import WireError


def reason(fn, *args) -> str:
    with pytest.raises(WireError) as e:
        fn(*args)
    return e.value.reason


def test_msg_round_trip_is_width_plus_a_few_bytes():
    for w in range(1, 8):
        for tick in (0, 127, 128, 65535, 10**6):
            p = wire.pack_msg(tick, bytes(range(w)))
            assert wire.unpack_msg(p, w) == (tick, bytes(range(w)))
            assert len(p) <= w + 8
    assert len(wire.pack_msg(100, b"\x01\x02")) == 2 + 4  # array, tick, bin header + 2 bytes


@pytest.mark.parametrize("payload,why", [
    (b"", "malformed"),
    (b"\xc1", "malformed"),
    (msgpack.packb({"tick": 1}), "malformed"),
    (msgpack.packb([1, "ab"]), "malformed"),
    (msgpack.packb([-1, b"ab"]), "malformed"),
    (msgpack.packb([True, b"ab"]), "malformed"),
    (msgpack.packb([1, b"ab", 3]), "malformed"),
    (msgpack.packb([1, b"abc"]), "width"),
    (msgpack.packb([1, b"x" * 100]), "oversized"),
    (b"\x92" + b"\xff" * 5000, "oversized"),
])
def test_bad_msgs_are_named(payload, why):
    assert reason(wire.unpack_msg, payload, 2) == why


def test_obs_round_trip_and_checks():
    p = wire.pack_obs(5, 1, True, wire.mask([0, 2]), 3, b"\0" * 8, b"\1" * 16)
    o = wire.unpack_obs(p)
    assert (o.tick, o.game, o.alive, wire.ids(o.roster), o.ctl_seq, len(o.intr)) == (5, 1, True, [0, 2], 3, 16)
    assert reason(wire.unpack_obs, wire.pack_obs(5, 1, True, 1, 3, b"\0" * 7, b"")) == "malformed"
    assert reason(wire.unpack_obs, wire.pack_obs(5, 1, True, 1, 3, b"\0" * 8, b"\0" * 9)) == "malformed"
    assert reason(wire.unpack_obs, msgpack.packb([1, 2, 3])) == "malformed"
    assert reason(wire.unpack_obs, b"\x97" + b"\0" * 5000) == "oversized"
    assert wire.points(b"\0\0\x80?\0\0\0@") == [(1.0, 2.0)]


def test_masks_travel_as_bytes_for_ids_up_to_255():
    for ids in ([], [0], [7, 8], list(range(15)), [63, 64], [0, 200, 255], list(range(256))):
        m = wire.mask(ids)
        assert wire.ids(wire.unpack_obs(wire.pack_obs(1, 0, True, m, 0, b"\0" * 8, b"")).roster) == ids
        assert wire.ids(wire.unpack_act(wire.pack_act(1, 0, m)).peers) == ids
        assert len(wire.mask_bytes(m)) == (max(ids, default=-1) + 8) // 8  # ceil((highest id + 1) / 8)
    obs = [1, 0, True, b"\x01", 0, b"\0" * 8, b""]
    for roster in (b"\x01\x00", b"\xff" * 33, "ab", -1):  # a trailing zero byte, ids past 255, not bytes
        assert reason(wire.unpack_obs, msgpack.packb(obs[:3] + [roster] + obs[4:])) == "malformed"
    assert reason(wire.unpack_act, msgpack.packb([3, 1, b"\x06\x00"])) == "malformed"


def test_a_wire_version_1_end_is_named():
    """Before ids passed 63, roster and peers were msgpack integers: such a payload is dropped as old_wire,
    with a message that says what runs at the other end."""
    old_obs = msgpack.packb([5, 1, True, 0b101, 3, b"\0" * 8, b""])
    old_act = msgpack.packb([3, -1, 6])
    for fn, payload in ((wire.unpack_obs, old_obs), (wire.unpack_act, old_act)):
        with pytest.raises(WireError, match="wire version 1") as e:
            fn(payload)
        assert e.value.reason == "old_wire"


def test_act_and_ctl():
    assert wire.unpack_act(wire.pack_act(3, -1, 6)) == (3, -1, 6, None, None)
    assert wire.unpack_act(wire.pack_act(-1, None, 0, {"run": "x"})).info == {"run": "x"}
    assert reason(wire.unpack_act, wire.pack_act(3, 2, 6)) == "malformed"
    assert reason(wire.unpack_act, msgpack.packb([3, 1, b"\x06", 7])) == "malformed"
    assert wire.unpack_ctl(wire.pack_ctl("out", 4, ids=[1]))["ids"] == [1]
    assert reason(wire.unpack_ctl, wire.pack_ctl("reboot", 4)) == "malformed"
    assert reason(wire.unpack_ctl, msgpack.packb({1: 2})) == "malformed"


def test_ids_and_keys():
    assert wire.parse_id("agentnet/t/msg/12") == 12 and wire.parse_id("agentnet/t/msg/255") == 255
    for bad in ("agentnet/t/msg/x", "agentnet/t/msg/-1", "agentnet/t/msg/256", "agentnet/t/msg/007", "a/b/msg/",
                "agentnet/t/msg/1000"):
        assert reason(wire.parse_id, bad) == "unknown_id"
    k = wire.Keys("alpha")
    assert (k.obs(1), k.msg("*"), k.ctl, k.alive(3)) == (
        "agentnet/alpha/obs/1", "agentnet/alpha/msg/*", "agentnet/alpha/ctl", "agentnet/alpha/alive/3")
    for bad in ("", "a/b", "a*", "x" * 65, "a b"):
        with pytest.raises(ValueError, match="team name"):
            wire.Keys(bad)
