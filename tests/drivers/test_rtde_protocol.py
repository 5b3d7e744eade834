"""RTDE and secondary codecs: round trips in every RTDE type, the variable table, the control
program template, and property tests that malformed input ends in a clean RtdeProtocolError."""

from __future__ import annotations

import math
import struct
import tracemalloc

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from urtune.errors import DriverError
from urtune_rtde import protocol as p
from urtune_rtde import script as S
from urtune_rtde import secondary as sec
from urtune_rtde import variables as V
from urtune_rtde.protocol import PackageReader, PackageType as T, RtdeProtocolError, Recipe

ALL_TYPES = list(p.TYPE_FORMATS)


def _value(t: str, k: int):
    return {
        "BOOL": k % 2 == 1, "UINT8": 250 - k, "UINT32": 4_000_000_000 + k, "UINT64": 2**63 + k,
        "INT32": -2_000_000_000 + k, "DOUBLE": math.pi * (k + 1),
        "VECTOR3D": (1.5, -2.25, 1e-300), "VECTOR6D": tuple(0.1 * i - k for i in range(6)),
        "VECTOR6INT32": (-2**31, 2**31 - 1, 0, -1, 7, k), "VECTOR6UINT32": (0, 2**32 - 1, 1, 2, 3, k),
    }[t]


def test_data_package_round_trip_in_every_type():
    names = tuple(f"v{i}" for i in range(len(ALL_TYPES)))
    r = Recipe(7, names, tuple(ALL_TYPES))
    values = [_value(t, i) for i, t in enumerate(ALL_TYPES)]
    pkg = r.pack(values)
    # header: size (whole package) and type 'U', then the recipe id
    size, ptype = struct.unpack_from(">HB", pkg)
    assert size == len(pkg) and ptype == T.DATA_PACKAGE and pkg[3] == 7
    # independent truth: the payload is the big-endian struct of the RTDE guide's sizes
    widths = {"BOOL": 1, "UINT8": 1, "UINT32": 4, "UINT64": 8, "INT32": 4, "DOUBLE": 8, "VECTOR3D": 24,
              "VECTOR6D": 48, "VECTOR6INT32": 24, "VECTOR6UINT32": 24}
    assert len(pkg) == 3 + 1 + sum(widths[t] for t in ALL_TYPES)
    [(t, payload)] = list(PackageReader().feed(pkg))
    out = r.unpack(payload)
    for t, a, b in zip(ALL_TYPES, values, out):
        assert (tuple(a) if isinstance(a, tuple) else a) == b, t
    assert struct.unpack_from(">d", pkg, 3 + 1 + 1 + 1 + 4 + 8 + 4)[0] == math.pi * 6  # the DOUBLE sits where the guide says


def test_control_messages_round_trip():
    freq, names = p.decode_setup_outputs(p.encode_setup_outputs(500.0, ["timestamp", "actual_q"]))
    assert freq == 500.0 and names == ["timestamp", "actual_q"]
    assert p.decode_setup_reply(p.encode_setup_reply(3, ["DOUBLE", "VECTOR6D"])) == (3, ["DOUBLE", "VECTOR6D"])
    assert p.decode_text_message(p.encode_text_message("hello", "me", p.TextLevel.WARNING)) == ("hello", "me", 2)
    assert p.decode_version_reply(p.encode_version_reply(5, 11, 2, 1234)) == (5, 11, 2, 1234)
    assert p.decode_names(b"a,b,") == ["a", "b"]  # ur_rtde ends its lists with a comma
    with pytest.raises(RtdeProtocolError):
        p.decode_names(b"a,,b")


def test_reader_splits_byte_by_byte_and_rejects_bad_headers():
    pkgs = p.encode(T.CONTROL_PACKAGE_START) + p.encode(T.TEXT_MESSAGE, p.encode_text_message("x"))
    r = PackageReader()
    got = [x for b in pkgs for x in r.feed(bytes([b]))]
    assert [t for t, _ in got] == [T.CONTROL_PACKAGE_START, T.TEXT_MESSAGE]
    with pytest.raises(RtdeProtocolError, match="less than the header"):
        list(PackageReader().feed(b"\x00\x02U"))
    with pytest.raises(RtdeProtocolError, match="unknown package type"):
        list(PackageReader().feed(b"\x00\x03z"))
    r = PackageReader()
    list(r.feed(b"\x00\x10U\x01"))
    with pytest.raises(RtdeProtocolError, match="closed inside a package"):
        r.eof()
    assert issubclass(RtdeProtocolError, DriverError)


def test_variable_table_matches_the_rtde_guide():
    out5 = V.outputs_for((5, 11))
    # every type in the table is an RTDE type; a few fields checked against the guide
    assert set(out5.values()) <= set(p.TYPE_FORMATS)
    expect = {"timestamp": "DOUBLE", "actual_q": "VECTOR6D", "target_qd": "VECTOR6D", "robot_mode": "INT32",
              "safety_mode": "INT32", "joint_mode": "VECTOR6INT32", "runtime_state": "UINT32",
              "actual_digital_input_bits": "UINT64", "actual_tool_accelerometer": "VECTOR3D",
              "output_bit_register_64": "BOOL", "output_int_register_24": "INT32", "tool_output_mode": "UINT8",
              "output_double_register_47": "DOUBLE", "speed_scaling": "DOUBLE"}
    for k, t in expect.items():
        assert out5[k] == t, k
    out3 = V.outputs_for((3, 15))
    assert "tool_output_mode" not in out3 and "ft_raw_wrench" not in out3  # e-Series only
    assert "output_int_register_30" not in V.outputs_for((3, 8))  # upper range since 3.9
    assert "actual_current_as_torque" in V.outputs_for((5, 23)) and "actual_current_as_torque" not in out5
    assert V.inputs_for((5, 11))["input_double_register_24"] == "DOUBLE"
    assert V.controller_rate((5, 11)) == 500.0 and V.controller_rate((3, 15)) == 125.0
    with pytest.raises(ValueError, match="3.x or 5.x"):
        V.parse_version("4.1")


def test_control_program_numbers_are_formatted_safely_and_parse_back():
    prm = S.ControlParams(register=24, period=0.002, acceleration=40.0, deceleration=7.5, watchdog_cycles=25,
                          max_velocity=(2.0, 2.0, 3.0, 3.0, 3.0, 3.0))
    text = S.render(prm)
    assert S.SIGNATURE in text and "speedj(qd, urtune_acc, urtune_period)" in text and "stopj(urtune_dec)" in text
    assert S.parse(text) == prm
    assert S.parse("def other():\n  movej([0,0,0,0,0,0])\nend\n") is None
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError):
            S.render(S.ControlParams(deceleration=bad))
    with pytest.raises(TypeError):
        S.render(S.ControlParams(acceleration="1)\nmovej(p[0,0,0,0,0,0])"))  # type: ignore[arg-type]
    assert S.parse_stop(S.render_stop(24, 5.0)) == (24, 5.0)


def test_secondary_messages_decode_and_unknown_subpackages_are_skipped():
    v = sec.encode_version_message("URControl", 5, 11, 3, 1234, "date")
    state = sec.encode_robot_state(
        timestamp_us=10, robot_mode=7, safety_mode=1, q=(0.1,) * 6, q_target=(0.2,) * 6, qd=(0.3,) * 6,
        current=(0.4,) * 6, joint_mode=(253,) * 6,
        extra_subpackages=struct.pack(">iB", 9, 99) + b"abcd" + struct.pack(">iB", 5, 4))
    r = sec.SecondaryReader()
    msgs = [sec.decode_message(t, b) for t, b in r.feed(v + state + struct.pack(">iB", 7, 42) + b"zz")]
    assert msgs[0].text == "5.11.3.1234" and msgs[0].project == "URControl"
    rs = msgs[1]
    assert rs.mode.robot_mode == 7 and rs.safety_mode == 1 and rs.joints.q == (0.1,) * 6
    assert rs.joints.joint_mode == (253,) * 6 and rs.skipped == (99, 4)
    assert msgs[2] is None  # unknown message type skipped by its length


# -- property tests: random, mutated, truncated, oversize --------------------------------
_VALID_RTDE = (
    p.encode(T.REQUEST_PROTOCOL_VERSION, p.encode_u16(2))
    + p.encode(T.CONTROL_PACKAGE_SETUP_OUTPUTS, p.encode_setup_outputs(500, ["timestamp", "actual_q"]))
    + p.encode(T.TEXT_MESSAGE, p.encode_text_message("hi"))
    + Recipe(1, ("timestamp", "actual_q"), ("DOUBLE", "VECTOR6D")).pack([1.0, (0.0,) * 6])
)
_RECIPE = Recipe(1, ("timestamp", "actual_q"), ("DOUBLE", "VECTOR6D"))


def _parse_rtde(data: bytes, chunk: int) -> None:
    """Everything a client/server does with bytes from the wire."""
    r = PackageReader()
    for i in range(0, len(data), chunk):
        for t, payload in r.feed(data[i:i + chunk]):
            assert len(payload) <= p.MAX_PACKAGE
            if t == T.DATA_PACKAGE:
                _RECIPE.unpack(payload)
            elif t == T.TEXT_MESSAGE:
                p.decode_text_message(payload)
            elif t == T.CONTROL_PACKAGE_SETUP_OUTPUTS:
                p.decode_setup_outputs(payload)
            elif t == T.CONTROL_PACKAGE_SETUP_INPUTS:
                p.decode_names(payload)
            elif t == T.REQUEST_PROTOCOL_VERSION:
                p.decode_u16(payload, "v")
            elif t == T.GET_URCONTROL_VERSION and payload:
                p.decode_version_reply(payload)
            else:
                p.decode_setup_reply(payload) if payload else None
        assert r.pending <= p.MAX_PACKAGE + chunk  # bounded, whatever the length field says
    r.eof()


def _parse_secondary(data: bytes, chunk: int) -> None:
    r = sec.SecondaryReader()
    for i in range(0, len(data), chunk):
        for t, body in r.feed(data[i:i + chunk]):
            sec.decode_message(t, body)
    r.eof()


def _mutate(data: bytes, edits: list[tuple[int, int]], cut: int) -> bytes:
    b = bytearray(data)
    for pos, val in edits:
        b[pos % len(b)] = val
    return bytes(b[: max(cut, 0) % (len(b) + 1)])


_settings = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_settings
@given(st.binary(max_size=600), st.integers(1, 64))
def test_rtde_parser_random_bytes(data, chunk):
    try:
        _parse_rtde(data, chunk)
    except RtdeProtocolError:
        pass


@_settings
@given(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6), st.integers(0, 10_000),
       st.integers(1, 64))
def test_rtde_parser_mutated_and_truncated(edits, cut, chunk):
    try:
        _parse_rtde(_mutate(_VALID_RTDE, edits, cut), chunk)
    except RtdeProtocolError:
        pass


_STATE = sec.encode_version_message("URControl", 5, 11, 0, 1) + sec.encode_robot_state(
    timestamp_us=1, robot_mode=7, safety_mode=1, q=(0.0,) * 6, q_target=(0.0,) * 6, qd=(0.0,) * 6,
    current=(0.0,) * 6, joint_mode=(253,) * 6)


@_settings
@given(st.binary(max_size=600), st.integers(1, 64))
def test_secondary_parser_random_bytes(data, chunk):
    try:
        _parse_secondary(data, chunk)
    except RtdeProtocolError:
        pass


@_settings
@given(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6), st.integers(0, 10_000),
       st.integers(1, 97))
def test_secondary_parser_mutated_and_truncated(edits, cut, chunk):
    try:
        _parse_secondary(_mutate(_STATE, edits, cut), chunk)
    except RtdeProtocolError:
        pass


@pytest.mark.parametrize("length", [2**31 - 1, 10**9, 70_000, -5, 3])
def test_secondary_oversize_length_is_refused_without_allocating(length):
    tracemalloc.start()
    try:
        with pytest.raises(RtdeProtocolError, match="length"):
            list(sec.SecondaryReader().feed(struct.pack(">iB", length, 16) + b"x" * 100))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 100_000


def test_rtde_length_field_cannot_grow_the_buffer():
    """A header claiming 65535 bytes followed by a trickle: the reader holds at most that."""
    r = PackageReader()
    list(r.feed(b"\xff\xffU"))
    for _ in range(65):
        list(r.feed(b"\x00" * 1000))
    assert r.pending <= p.MAX_PACKAGE + 1000
    with pytest.raises(RtdeProtocolError):  # the next header (zeros) is invalid
        list(r.feed(b"\x00" * 1000))


@pytest.mark.parametrize("seconds", [1.9999996, 0.9999999, 1e-9, 0.0, 0.25, 3.0])
def test_every_socket_wait_is_a_timeval_the_kernel_takes(seconds):
    """The client's socket timeouts (SO_RCVTIMEO/SO_SNDTIMEO, its deadline in the kernel): a wait
    just under a whole second rounds up with the carry (the kernel refuses 10⁶ µs: EDOM), and a
    wait that rounds to nothing is 1 µs, never 0 (which would mean no timeout at all)."""
    import socket

    from urtune_rtde.client import _timeval

    sec, usec = struct.unpack("@ll", _timeval(seconds))
    assert 0 <= usec < 1_000_000 and sec * 1_000_000 + usec == max(round(seconds * 1e6), 1)
    with socket.socket() as s:  # the kernel takes it (it refused the old 1 s + 10⁶ µs) and keeps a timeout
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(seconds))
        kept = struct.unpack("@ll", s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.calcsize("@ll")))
    assert kept[0] * 1_000_000 + kept[1] >= sec * 1_000_000 + usec > 0  # rounded up to the kernel's tick
