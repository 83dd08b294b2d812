"""The bus key's stamps (rfidloc.busauth), without a bus: the quick form of
tests/reliability/test_bus_queries.py's bus-key tests."""

from __future__ import annotations

import json

import pytest

from rfidloc.busauth import BusAuth, Freshness, Unauthenticated, bus_key

KEY = "a-bus-key-of-the-test"
POSE_KEY = "rfid/v1/lab/poses/box"


def test_a_pose_signed_with_the_key_verifies_and_a_change_or_another_key_does_not() -> None:
    service, consumer = BusAuth(bus_key(KEY), "rfidloc"), BusAuth(bus_key(KEY), "consumer")
    stamp = service.sign_pose(POSE_KEY, b'{"x":1}')
    assert consumer.verify_pose(POSE_KEY, b'{"x":1}', stamp)
    assert not consumer.verify_pose(POSE_KEY, b'{"x":9}', stamp)  # another payload
    assert not consumer.verify_pose("rfid/v1/lab/poses/crate", b'{"x":1}', stamp)  # another key
    assert not BusAuth(bus_key(KEY + "!"), "x").verify_pose(POSE_KEY, b'{"x":1}', stamp)
    assert not consumer.verify_pose(POSE_KEY, b'{"x":1}', None)
    old = json.loads(stamp or b"") | {"t": json.loads(stamp or b"")["t"] - 31}
    assert not consumer.verify_pose(POSE_KEY, b'{"x":1}', json.dumps(old).encode())  # stale
    assert BusAuth(None, "open").verify_pose(POSE_KEY, b"{}", None)  # open: nothing checked


def test_a_pose_reply_is_bound_to_its_query_and_a_query_stamp_is_used_once() -> None:
    service, consumer = BusAuth(bus_key(KEY), "rfidloc"), BusAuth(bus_key(KEY), "consumer")
    nonce, query = consumer.sign_query("rfid/v1/lab/poses/**")
    assert service.verify_query("rfid/v1/lab/poses/**", query) == (nonce, "consumer")
    with pytest.raises(Unauthenticated, match="replayed"):
        service.verify_query("rfid/v1/lab/poses/**", query)
    with pytest.raises(Unauthenticated):
        BusAuth(bus_key("another-key-entirely"), "s").verify_query("rfid/v1/lab/poses/**", query)
    with pytest.raises(Unauthenticated):
        BusAuth(None, "open").verify_query("rfid/v1/lab/poses/**", query)
    reply = service.sign_pose_reply(nonce, POSE_KEY, b'{"x":1}')
    assert consumer.verify_pose_reply(nonce, POSE_KEY, b'{"x":1}', reply)
    other_nonce, _ = consumer.sign_query("rfid/v1/lab/poses/**")
    assert not consumer.verify_pose_reply(other_nonce, POSE_KEY, b'{"x":1}', reply)  # replayed
    # a published pose is no reply (and the reverse)
    assert not consumer.verify_pose(POSE_KEY, b'{"x":1}', reply)


def test_freshness_refuses_a_pose_not_newer_than_the_last_on_its_key() -> None:
    fresh = Freshness(30.0)
    assert fresh.take("a", 10.0) and fresh.take("b", 10.0)
    assert not fresh.take("a", 10.0) and not fresh.take("a", 9.0)
    assert fresh.take("a", 10.5)


def test_the_bus_key_wins_over_the_tokens() -> None:
    from_key = BusAuth.from_settings("i", KEY, "write", "read")
    assert from_key.key == bus_key(KEY)
    assert BusAuth.from_settings("i", None, "write", "read").key == (
        BusAuth.from_tokens("i", "write", "read").key
    )
    assert not BusAuth.from_settings("i", None, None, None).enabled


def test_invented_sources_cost_a_derivation_each_not_memory() -> None:
    """Messages naming ever new readers (each with a stamp that names its own key's source)
    leave at most MAX_KEPT_SOURCES derived keys behind, and a real source's signature still
    verifies after the flood."""
    from rfidloc import busauth

    auth = BusAuth(bus_key("a deployment's bus key"), "svc")
    payload = b'{"rounds": []}'
    for i in range(busauth.MAX_KEPT_SOURCES + 500):
        key = f"rfid/v1/lab/reads/forged-{i}"
        source = busauth.input_source(key)
        assert source is not None
        stamp = json.dumps({"instance": "x", "signer": source, "t": 0.0, "mac": "00"})
        with pytest.raises(Unauthenticated):
            auth.input_time(key, payload, stamp.encode(), [source])
    assert len(auth._sources) == busauth.MAX_KEPT_SOURCES
    master = auth.key
    assert master is not None
    signer = busauth.InputSigner("reader", master=master)
    key = "rfid/v1/lab/reads/real-reader"
    attachment = signer.sign(key, payload)
    assert attachment is not None
    assert auth.input_time(key, payload, attachment, ["lab/reader/real-reader"]) > 0
