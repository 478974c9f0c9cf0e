"""The hand decoders of ``biosteer.runtime.cdr`` against cyclonedds' own deserializer."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys

import numpy as np
import pytest
from cyclonedds.idl._support import Endianness

from biosteer.runtime import cdr
from biosteer.runtime.messages import (
    Bool,
    Header,
    Point,
    Pose,
    PoseStamped,
    Quaternion,
    Range,
    Time,
)
from test_ros_procs import dds_env, domain_fixture  # noqa: F401 - the `domain` fixture

ENCODINGS = [(e, v2) for e in (Endianness.Little, Endianness.Big) for v2 in (False, True)]
SPECIAL = [0.0, -0.0, math.inf, -math.inf, math.nan, 1e308, -5e-324]


def _value(rng: np.random.Generator) -> float:
    return float(rng.choice(SPECIAL)) if rng.random() < 0.1 else float(rng.normal(0, 10))


def _frame(rng: np.random.Generator) -> str:
    # every length 0..15 lands the string's end on each alignment; some non-ASCII text
    return "".join(rng.choice(list("abcxyz/_0123é"), size=int(rng.integers(0, 16))))


def _pose(rng: np.random.Generator) -> PoseStamped:
    stamp = Time(int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 2**32)))
    return PoseStamped(Header(stamp, _frame(rng)),
                       Pose(Point(*(_value(rng) for _ in range(3))),
                            Quaternion(*(_value(rng) for _ in range(4)))))


def _range(rng: np.random.Generator) -> Range:
    stamp = Time(int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 2**32)))
    f32 = [float(np.float32(v if not math.isfinite(v) or abs(v) < 3e38 else 1e38))
           for v in (_value(rng) for _ in range(4))]
    return Range(Header(stamp, _frame(rng)), int(rng.integers(0, 256)), *f32)


def _same(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)  # nan == nan, -0.0 != 0.0


def _matches(fields: cdr.PoseFields | cdr.RangeFields, msg: PoseStamped | Range) -> bool:
    stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
    if isinstance(msg, Range):
        return isinstance(fields, cdr.RangeFields) and (fields.sec, fields.nanosec) == stamp \
            and fields.frame_id == msg.header.frame_id and _same(fields.range, msg.range)
    p, q = msg.pose.position, msg.pose.orientation
    want = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    return isinstance(fields, cdr.PoseFields) and (fields.sec, fields.nanosec) == stamp \
        and all(_same(a, b) for a, b in zip(fields[2:], want, strict=True))


MESSAGES = {PoseStamped: (_pose, cdr.pose_stamped), Range: (_range, cdr.range_reading)}


@pytest.mark.parametrize("kind", [PoseStamped, Range])
@pytest.mark.parametrize(("endianness", "v2"), ENCODINGS)
def test_fields_equal_cyclonedds_in_every_encoding(kind: type, endianness: Endianness,
                                                   v2: bool) -> None:
    make, decode = MESSAGES[kind]
    rng = np.random.default_rng(1)
    for _ in range(300):
        data = make(rng).serialize(endianness=endianness, use_version_2=v2)
        for padded in (data, data.ljust(-(-len(data) // 4) * 4, b"\0")):
            fields = decode(padded)
            assert fields is not None and _matches(fields, kind.deserialize(padded))


def test_corrupted_bytes_never_raise_and_never_disagree_with_cyclonedds() -> None:
    """Truncations, flipped bytes and random lengths: the decoders return None or what the
    deserializer reads."""
    rng = np.random.default_rng(3)
    decoded = refused = 0
    for k in range(3000):
        kind = (PoseStamped, Range)[k % 2]
        make, decode = MESSAGES[kind]
        endianness, v2 = ENCODINGS[k % 4]
        data = bytearray(make(rng).serialize(endianness=endianness, use_version_2=v2))
        if rng.random() < 0.3:
            data = data[:int(rng.integers(0, len(data)))]
        else:
            for _ in range(int(rng.integers(1, 4))):
                data[int(rng.integers(0, len(data)))] = int(rng.integers(0, 256))
        raw = bytes(data)
        fields = decode(raw)
        try:
            back = kind.deserialize(raw)
        except Exception:
            back = None
        if fields is None:
            refused += 1
            continue
        decoded += 1
        assert back is not None and _matches(fields, back), raw.hex()
    assert decoded > 1000 and refused > 500, (decoded, refused)


def test_bytes_that_hold_no_message_are_refused() -> None:
    good = PoseStamped(Header(Time(1, 2), "world"), Pose()).serialize()
    assert cdr.pose_stamped(good) is not None
    cases = {
        "empty": b"",
        "encapsulation 0x0002 (PL_CDR)": good[:1] + b"\x02" + good[2:],
        "first byte not 0": b"\x01" + good[1:],
        "frame_id length 0": good[:12] + b"\0\0\0\0" + good[16:],
        "frame_id length 2^32-1": good[:12] + b"\xff\xff\xff\xff" + good[16:],
        "frame_id without its NUL": good[:21] + b"x" + good[22:],
    }
    for what, data in cases.items():
        assert cdr.pose_stamped(data) is None, what
        assert cdr.range_reading(data) is None, what
    sonar = Range(Header(Time(1, 2), "p1/sonar_3"), 0, 0.5, 0.1, 5.0, 1.0).serialize()
    assert cdr.range_reading(sonar) == (1, 2, "p1/sonar_3", 1.0)
    assert cdr.pose_stamped(good[:-1]) is None and cdr.range_reading(sonar[:-1]) is None
    bad_text = Range(Header(Time(1, 2), "ab"), 0, 0.5, 0.1, 5.0, 1.0).serialize()
    bad_text = bad_text[:16] + b"\xff\xfe" + bad_text[18:]
    assert cdr.range_reading(bad_text) is None
    with pytest.raises(UnicodeDecodeError):
        Range.deserialize(bad_text)
    bad_pose = good[:16] + b"\xff" + good[17:]
    assert cdr.pose_stamped(bad_pose) is None


TAKE = r"""
import json, sys, time
from biosteer.runtime import cdr, dds
from biosteer.runtime.messages import Header, Point, Pose, PoseStamped, Quaternion, Time
cfg = dds.DdsConfig.loopback(int(sys.argv[1]))
out = dds.writer(cfg, "/p1/pose", PoseStamped, dds.best_effort_qos())
raw, plain = (dds.reader(cfg, "/p1/pose", PoseStamped, dds.best_effort_qos(64)) for _ in "ab")
time.sleep(0.5)
sent = [PoseStamped(Header(Time(k, 7 * k), "w" * k), Pose(Point(0.5 * k, -k, 0.0),
                    Quaternion(0.0, 0.0, 0.6, 0.8))) for k in range(20)]
for msg in sent:
    out.write(msg)
time.sleep(0.5)
got, taken = dds.take_serialized(raw, 100), plain.take(N=100)
print(json.dumps({
    "n": [len(got), len(taken)],
    "same": [PoseStamped.deserialize(b) == m == s for (b, _), m, s in zip(got, taken, sent)],
    "fields": [cdr.pose_stamped(b) == (k, 7 * k, 0.5 * k, -k, 0.0, 0.0, 0.0, 0.6, 0.8)
               for k, (b, _) in enumerate(got)],
    "info": [i.valid_data and i.publication_handle == s.sample_info.publication_handle
             for (_, i), s in zip(got, taken)],
    "empty": len(dds.take_serialized(raw, 100)),
}))
"""


def test_take_serialized_hands_over_what_take_deserializes(domain: int) -> None:
    """Two readers of one writer over DDS: ``take_serialized``'s bytes and sample infos are
    the samples ``DataReader.take`` returns, in the same order."""
    done = subprocess.run([sys.executable, "-c", TAKE, str(domain)], env=dds_env(domain),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    res = json.loads(done.stdout)
    assert res["n"] == [20, 20]
    assert all(res["same"]) and all(res["fields"]) and all(res["info"]), res
    assert res["empty"] == 0


def test_bool_reads_as_cyclonedds_reads_it() -> None:
    for endianness, v2 in ENCODINGS:
        head = Bool(False).serialize(endianness=endianness, use_version_2=v2)[:4]
        for byte in range(256):
            data = head + bytes([byte]) + b"\0\0\0"
            assert cdr.boolean(data) is Bool.deserialize(data).data
    assert cdr.boolean(b"\0\x01\0\0") is None and cdr.boolean(b"\0\x02\0\0\x01") is None


def test_every_stamp_is_read_by_one_conversion() -> None:
    """Poses, sonar, sent messages and logged ticks all read a stamp through
    ``cdr.stamp_seconds``: in range it is sec + nanosec / 10^9, out of range it is malformed."""
    assert cdr.stamp_seconds(1_700_000_000, 999_999_999) == 1_700_000_000 + 0.999999999
    assert cdr.stamp_seconds(-3, 0) == -3.0
    for nanosec in (1_000_000_000, 2**32 - 1, -1):
        assert cdr.stamp_seconds(5, nanosec) is None
        with pytest.raises(ValueError, match=r"stamp.nanosec = .*must be in \[0, 10\^9\)"):
            cdr.checked_seconds(5, nanosec)
    t = Time.from_seconds(1_700_000_000.25)
    assert t.to_seconds() == cdr.stamp_seconds(t.sec, t.nanosec) == 1_700_000_000.25
    with pytest.raises(ValueError, match=r"stamp\.nanosec"):
        Time(1, 1_000_000_000).to_seconds()
