"""The zenoh pieces that need no network: robot IDs and keys, the protocol objects, the
bounded JSON parser, command authentication (HMAC, replay guard), the session config
urtune builds (scouting off, explicit endpoints), and input checking at the CLI edge
(exit 2 naming the field)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from zenoh_support import free_port
from urtune.app.cli import main
from urtune.errors import ConfigError, DriverError
from urtune_wire.keys import is_pattern, key, robot_from_key, validate_robot
from urtune_wire import bounded
from urtune_wire.auth import AuthError, AuthTag, Signer, Verifier, mac, new_key
from urtune_wire.protocol import LeaseRequest, WireProtocolError, StateTag, TuneRequest
from urtune_wire.session import SessionOptions, resolve_mode
from urtune_zenoh import ZenohConfig, ZenohDriver


@pytest.mark.parametrize("robot", ["r1", "cell1/r2", "plant-a/cell_3/ur5e.left"])
def test_valid_robot_ids(robot: str) -> None:
    assert validate_robot(robot) == robot
    assert robot_from_key(key(robot, "alive"), "alive") == robot
    assert not is_pattern(robot)


@pytest.mark.parametrize("robot", ["", "a b", "cell1/", "/r1", "cell1/*", "a/$x", "cell1/state", "r?"])
def test_invalid_robot_ids(robot: str) -> None:
    with pytest.raises(ConfigError, match="robot"):
        validate_robot(robot)


def test_patterns() -> None:
    assert validate_robot("cell1/*", pattern=True) and is_pattern("cell1/*") and is_pattern("**")
    with pytest.raises(ConfigError):
        validate_robot("cell1/r*", pattern=True)  # wildcards are whole chunks
    assert robot_from_key("urtune/a/b/info", "info") == "a/b"
    assert robot_from_key("urtune/info", "info") is None and robot_from_key("other/a/info", "info") is None


def test_protocol_objects_round_trip_and_reject_garbage() -> None:
    tag = AuthTag("0123456789abcdef", 7, 3, "ab" * 32)
    assert AuthTag.decode(tag.encode()) == tag
    assert StateTag.decode(StateTag(3, "e1").encode()) == StateTag(3, "e1")
    signed = StateTag(4, "e1", AuthTag("0123456789abcdef", 9, 4, "cd" * 32))
    assert StateTag.decode(signed.encode()) == signed
    req = LeaseRequest("acquire", client="me", timeout=0.5)
    assert LeaseRequest.decode(req.encode()) == req
    t = TuneRequest("start", spec={"joint": 2})
    assert TuneRequest.decode(t.encode()) == t
    for raw in (None, b"", b"nope", b"[]", b'{"lease":"x"}', b'{"lease":"0123456789abcdef","n":true,"mac":"00"}',
                b'{"lease":"0123456789abcdef","n":1,"mac":"zz"}', b'{"lease":"","n":1,"mac":"' + b"0" * 64 + b'"}'):
        with pytest.raises(AuthError):
            AuthTag.decode(raw)
    for raw in (b'{"op":"grab"}', b'{"op":"acquire","timeout":0}', b'{"op":"acquire","client":5}'):
        with pytest.raises(WireProtocolError):
            LeaseRequest.decode(raw)
    for raw in (b'{"op":"start"}', b'{"op":"result"}', b'{"op":"log","job":"x/../.."}', b'{"op":"jobs","offset":-1}'):
        with pytest.raises(WireProtocolError):
            TuneRequest.decode(raw)


NESTED = b"[" * 100_000 + b"]" * 100_000


@pytest.mark.parametrize("raw, why", [
    (NESTED, "nested deeper"),
    (b'{"a":' * 40_000 + b"1" + b"}" * 40_000, "nested deeper"),
    (b'{"qd": [' + b"9" * 400 + b"]}", "not valid JSON"),
    (b'{"x": 1e999}', "not valid JSON"),
    (b'{"x": NaN}', "not valid JSON"),
    (b"\xff\xfe{", "not valid JSON"),
    (b"x" * 300_000, "bytes, more than"),
])
def test_bounded_parser_refuses_what_would_hurt(raw: bytes, why: str) -> None:
    with pytest.raises(WireProtocolError, match=why):
        bounded.loads(raw, "payload", bounded.QUERY, WireProtocolError)


def test_bounded_parser_depth_is_exact_and_ignores_strings() -> None:
    assert bounded.depth(b'{"a": [[1, 2], {"b": "[[[[[[[[[["}]}') == 3
    assert bounded.depth(b"[]") == 1 and bounded.depth(b"1") == 0
    deep = b"[" * 16 + b"]" * 16
    assert bounded.loads(deep, "ok", bounded.QUERY) == [[[[[[[[[[[[[[[[]]]]]]]]]]]]]]]]
    with pytest.raises(ValueError, match="deeper than 8"):
        bounded.loads(deep, "deep", bounded.COMMAND)
    s = b'{"t": 0.1, "q": [0.1, 0.2], "s": "\\"[[[[[[[[[[[\\""}'  # escaped quotes inside a string
    assert bounded.loads(s, "esc", bounded.COMMAND)["q"] == [0.1, 0.2]


def test_mac_covers_every_field_and_replays_are_rejected() -> None:
    key = new_key()
    signer, verifier = Signer(key, "cell1/r1", "00112233aabbccdd"), Verifier(key, "cell1/r1", "00112233aabbccdd")
    payload = b'{"t":0.0,"qd":[0.1,0,0,0,0,0]}'
    t1 = signer.tag("command", payload, 5)
    verifier.check("command", t1, payload)
    with pytest.raises(AuthError, match="replayed") as e:
        verifier.check("command", t1, payload)  # the very same message again
    assert e.value.kind == "replay"
    t2, t3 = signer.tag("command", payload, 6), signer.tag("command", payload, 7)
    verifier.check("command", t3, payload)
    with pytest.raises(AuthError, match="out of order"):
        verifier.check("command", t2, payload)  # older than one accepted
    t4 = signer.tag("command", payload, 8)
    for forged in (AuthTag(t4.lease, t4.n + 1000, t4.seq, t4.mac),          # sequence number changed
                   AuthTag(t4.lease, t4.n, t4.seq + 1000, t4.mac),          # state changed
                   AuthTag("ffffffffffffffff", t4.n, t4.seq, t4.mac)):      # another lease
        with pytest.raises(AuthError) as e:
            verifier.check("command", forged, payload)
        assert e.value.kind == "bad_mac"
    with pytest.raises(AuthError):
        verifier.check("command", t4, payload.replace(b"0.1", b"0.4"))  # payload changed
    with pytest.raises(AuthError):
        verifier.check("renew", t4, payload)  # another channel
    other = Verifier(new_key(), "cell1/r1", t4.lease)
    with pytest.raises(AuthError):
        other.check("command", t4, payload)  # another key
    verifier.check("command", t4, payload)  # the genuine one still passes after all that
    # the MAC is HMAC-SHA256 over the documented fields (an independent recomputation)
    import hashlib
    import hmac as _hmac
    want = _hmac.new(key, b"urtune-mac/1|cell1/r1|command|00112233aabbccdd|%d|8|" % t4.n + payload, hashlib.sha256).hexdigest()
    assert t4.mac == want == mac(key, "cell1/r1", "command", t4.lease, t4.n, 8, payload)


def test_session_config_disables_scouting_and_listens_only_where_told(tmp_path: Path) -> None:
    conf = SessionOptions(mode="peer", listen=("tcp/127.0.0.2:7000",), connect=("tcp/127.0.0.2:7001",)).config()
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.2:7000"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.2:7001"]
    # a user's file is loaded, and the flags override its mode and endpoints
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "router", scouting: { multicast: { enabled: true } }, '
                 'listen: { endpoints: ["tcp/127.0.0.2:9"] }, transport: { link: { tx: { lease: 4321 } } } }')
    conf = SessionOptions(mode="peer", connect=("tcp/127.0.0.2:7001",), config_file=str(f)).config()
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.2:9"]  # kept: no --listen given
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.2:7001"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 4321
    conf = SessionOptions(mode="peer", listen=("tcp/127.0.0.2:7002",), config_file=str(f)).config()
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.2:7002"]  # the flag wins
    g = tmp_path / "nolisten.json5"
    g.write_text("{ }")
    conf = SessionOptions(mode="peer", config_file=str(g)).config()
    assert json.loads(conf.get_json("listen/endpoints")) == []  # never every interface by default
    with pytest.raises(ConfigError, match="zenoh-config"):
        SessionOptions(config_file=str(tmp_path / "missing.json5")).config()
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="zenoh-config"):
        SessionOptions(config_file=str(bad)).config()
    with pytest.raises(ConfigError, match="endpoint"):
        SessionOptions(listen=("127.0.0.2:7000",)).config()


def test_session_mode_auto() -> None:
    assert resolve_mode("auto", ["tcp/127.0.0.2:1"]) == "client"
    assert resolve_mode("auto", ["tcp/127.0.0.2:1", "tcp/127.0.0.2:2"]) == "peer"
    assert resolve_mode("peer", ["tcp/127.0.0.2:1"]) == "peer"


def test_driver_config_checks_its_fields() -> None:
    cfg = ZenohConfig.from_options({"robot": "cell1/*", "connect": "tcp/127.0.0.2:1, tcp/127.0.0.2:2", "lease_timeout": "0.5"})
    assert cfg.connect == ["tcp/127.0.0.2:1", "tcp/127.0.0.2:2"] and cfg.lease_timeout == 0.5
    with pytest.raises(ConfigError, match="robot"):
        ZenohConfig.from_options({})
    with pytest.raises(ConfigError, match="robot"):
        ZenohConfig.from_options({"robot": "a b"})
    with pytest.raises(ConfigError, match="connect"):
        ZenohConfig.from_options({"robot": "r", "connect": "localhost:7447"})
    with pytest.raises(ConfigError, match="lease_timeout"):
        ZenohConfig.from_options({"robot": "r", "lease_timeout": "0.001"})
    with pytest.raises(ConfigError, match="unknown option"):
        ZenohConfig.from_options({"robot": "r", "hots": "x"})
    with pytest.raises(ConfigError, match="edge"):
        ZenohConfig.from_options({"robot": "r", "edge": "sometimes"})


@pytest.mark.parametrize("argv", [
    ["--driver", "zenoh", "--robot", "a b", "status"],
    ["--driver", "zenoh", "-o", "timeout=-1", "--robot", "r", "status"],
    ["--driver", "lti", "bridge"],
    ["--driver", "lti", "bridge", "--robot", "r", "--lease-timeout", "0"],
    ["--driver", "lti", "bridge", "--robot", "r", "--listen", "nowhere"],
    ["--driver", "lti", "bridge", "--robot", "r", "--zenoh-config", "/nonexistent.json5"],
    ["--driver", "zenoh", "bridge", "--robot", "r"],
    ["robots", "--connect", "bogus"],
])
def test_bad_cli_input_exits_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert capsys.readouterr().err.strip()


def test_no_bridge_there_is_a_runtime_failure() -> None:
    import anyio

    ep = f"tcp/127.0.0.2:{free_port()}"  # nothing listens here

    async def run(mode: str) -> None:
        async with ZenohDriver(robot="nobody", connect=ep, mode=mode, timeout=0.5):
            pass

    for mode in ("client", "peer"):
        with pytest.raises(DriverError):
            anyio.run(run, mode)


def test_replies_are_signed_for_one_request_and_owner_proofs_for_one_lease() -> None:
    """The reply tag binds the lease, the request's channel and counter, the operation, ok or
    error and the bytes (recomputed independently); the owner proof binds the lease."""
    import hashlib
    import hmac as _hmac

    from urtune_wire.auth import check_owner_proof, owner_proof

    key = bytes(range(32))
    bridge, station = Signer(key, "c/r", "00112233aabbccdd"), Verifier(key, "c/r", "00112233aabbccdd")
    body, meta = b'{"job":"ab12cd34ef56ab78","state":"done"}', b'{"offset":0}'
    att = bridge.reply("tune", 7, "result", True, body, meta)
    tag = station.check_reply("tune", 7, "result", att, body)
    assert tag.ok and tag.meta == meta
    head = b"urtune-reply/1|c/r|00112233aabbccdd|tune|7|result|ok|%d|" % len(meta)
    assert tag.mac == _hmac.new(key, head + meta + body, hashlib.sha256).hexdigest()
    for channel, n, op, payload in (("tune", 8, "result", body), ("lease", 7, "result", body), ("tune", 7, "jobs", body),
                                    ("tune", 7, "result", body + b" ")):
        with pytest.raises(AuthError):  # another request, channel, operation or body
            station.check_reply(channel, n, op, att, payload)
    forged = json.loads(att)
    forged["ok"] = False  # a success turned into an error (or back) no longer verifies
    with pytest.raises(AuthError):
        station.check_reply("tune", 7, "result", json.dumps(forged).encode(), body)
    with pytest.raises(AuthError):  # another key (an impersonator's own)
        Verifier(bytes(32), "c/r", "00112233aabbccdd").check_reply("tune", 7, "result", att, body)
    owner = bytes(range(1, 33))
    p = owner_proof(owner, "c/r", "00112233aabbccdd", "result", "ab12cd34ef56ab78")
    assert check_owner_proof(owner, "c/r", "00112233aabbccdd", "result", "ab12cd34ef56ab78", p)
    assert not check_owner_proof(owner, "c/r", "ffeeddccbbaa9988", "result", "ab12cd34ef56ab78", p)  # another lease
    assert not check_owner_proof(owner, "c/r", "00112233aabbccdd", "collect", "ab12cd34ef56ab78", p)  # another op
    assert not check_owner_proof(owner, "c/r", "00112233aabbccdd", "result", "ab12cd34ef56ab78", "0" * 64)


def test_bounded_depth_is_exact_across_chunks() -> None:
    from urtune.bounded import _CHUNK, depth

    raw = b"[" * 5 + b" " * (_CHUNK - 3) + b"[" * 7 + b"1" + b"]" * 12  # the deepest point lies beyond a chunk edge
    assert depth(raw) == 12
    assert depth(b'["' + b"[" * (_CHUNK + 10) + b'"]') == 1  # a string spanning chunks is no nesting


def test_every_test_the_threat_model_names_exists() -> None:
    """docs/network.md's threat model holds each line with a test: the tests it names exist."""
    import re

    root = Path(__file__).resolve().parents[2]
    text = (root / "docs" / "network.md").read_text(encoding="utf-8")
    model = text[text.index("## Threat model"):text.index("## Security: TLS")]
    named = re.findall(r"`(test_zenoh_\w+\.py)?(?:::)?(test_\w+)?`", model)
    files, current = set(), None
    pairs = []
    for f, name in named:
        current = f or current
        if f:
            files.add(f)
        if name:
            pairs.append((current, name))
    assert len(pairs) >= 15 and files
    for f, name in pairs:
        source = (root / "tests" / "plugins" / f).read_text(encoding="utf-8")
        assert f"def {name}(" in source, f"{f}::{name} named by the threat model does not exist"


def test_a_signed_request_takes_one_signed_reply_and_rejects_the_rest() -> None:
    """Over real zenoh: answers that are unsigned, signed for another request, and a second
    copy of the genuine one are all counted as rejected; the genuine one is taken."""
    from zenoh_support import endpoint, raw_session

    from urtune_wire.client import signed_request

    key, robot, lease = bytes(range(32)), "p/r1", "00112233aabbccdd"
    bridge = Signer(key, robot, lease)
    ep = endpoint(free_port())
    server = raw_session(listen=(ep,))

    def answer(q) -> None:
        n = json.loads(q.attachment.to_bytes())["n"]
        body = b'{"job":"ab12cd34ef56ab78","state":"done"}'
        q.reply("urtune/p/r1/tune", b'{"forged":true}')  # no tag at all
        q.reply("urtune/p/r1/tune", body, attachment=bridge.reply("tune", n + 1, "result", True, body))  # another request
        q.reply("urtune/p/r1/tune", body, attachment=bridge.reply("tune", n, "result", True, body))  # the one
        q.reply("urtune/p/r1/tune", body, attachment=bridge.reply("tune", n, "result", True, body))  # a copy of it

    qable = server.declare_queryable("urtune/p/r1/tune", answer)
    client = raw_session(connect=(ep,), mode="client")
    try:
        import time

        time.sleep(0.3)
        r = signed_request(client, "urtune/p/r1/tune", "tune", "result", b'{"op":"result"}', Signer(key, robot, lease),
                           Verifier(key, robot, lease), timeout=2.0)
    finally:
        qable.undeclare()
        client.close()
        server.close()
    assert r.ok is True and json.loads(r.payload)["state"] == "done"
    # the unsigned and the misdirected ones came first; the copy is counted when it is in by
    # the time the genuine one is taken (the request returns then), and is never taken
    assert r.rejected in (2, 3), r
