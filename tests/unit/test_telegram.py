import binascii
import struct

import pytest

from skelfuse.outputs.telegram import (
    LENGTH,
    SafetyState,
    StatusBit,
    Telegram,
    TelegramChecker,
    TelegramError,
    pack_zone_states,
)


def telegram(seq=1, **kw):
    base = dict(
        connection_id=7,
        sequence=seq,
        timestamp_ms=1000 + seq,
        data_age_ms=40,
        state=SafetyState.CLEAR,
        status=StatusBit.CALIBRATED | StatusBit.PERSON,
        zone_states=pack_zone_states([SafetyState.CLEAR, SafetyState.WARN]),
    )
    base.update(kw)
    return Telegram(**base)


def test_layout_matches_the_documented_offsets():
    t = telegram(
        seq=0x1234,
        timestamp_ms=0xA1B2C3D4,
        data_age_ms=65535,
        state=SafetyState.STOP,
        min_separation_mm=850,
        required_separation_mm=1200,
        cameras_ok=1,
        cameras_configured=2,
        zone_set=3,
        config_digest=0xBEEF,
    )
    b = t.pack()
    assert len(b) == LENGTH == 32
    assert b[0:2] == b"SF"
    assert b[2] == 1
    assert b[3] == 32
    assert struct.unpack_from("<H", b, 4)[0] == 7
    assert struct.unpack_from("<H", b, 6)[0] == 0x1234
    assert struct.unpack_from("<I", b, 8)[0] == 0xA1B2C3D4
    assert struct.unpack_from("<H", b, 12)[0] == 65535
    assert b[14] == 2
    assert b[15] == 0b101
    assert struct.unpack_from("<H", b, 16)[0] == 0b11111111_11110100  # slot 0 CLEAR, 1 WARN, rest 3
    assert struct.unpack_from("<HH", b, 18) == (850, 1200)
    assert tuple(b[22:26]) == (1, 2, 3, 0)
    assert struct.unpack_from("<H", b, 26)[0] == 0xBEEF
    assert struct.unpack_from("<I", b, 28)[0] == binascii.crc32(b[:28])
    back = Telegram.unpack(b, 7)
    assert back == t
    assert back.zone(0) is SafetyState.CLEAR
    assert back.zone(1) is SafetyState.WARN
    assert back.zone(7) is SafetyState.UNKNOWN


@pytest.mark.parametrize(
    ("offset", "value", "fault"),
    [
        (0, 0x00, "magic"),
        (2, 3, "version"),
        (3, 31, "length"),
        (20, 0x55, "crc"),
        (31, 0x00, "crc"),
    ],
)
def test_corrupted_bytes_are_refused_with_the_check_that_failed(offset, value, fault):
    b = bytearray(telegram().pack())
    b[offset] = value if b[offset] != value else value ^ 1
    if fault != "crc":  # keep the CRC right so that the field check itself is exercised
        b[28:32] = struct.pack("<I", binascii.crc32(bytes(b[:28])))
    with pytest.raises(TelegramError) as e:
        Telegram.unpack(bytes(b))
    assert e.value.fault == fault


def test_wrong_connection_id_and_out_of_range_fields():
    with pytest.raises(TelegramError, match="connection_id: expected 8, got 7"):
        Telegram.unpack(telegram().pack(), 8)
    with pytest.raises(ValueError, match=r"sequence: expected 0\.\.65535, got 70000"):
        telegram(seq=70000).pack()
    with pytest.raises(ValueError, match="at most 8 zones"):
        pack_zone_states([SafetyState.CLEAR] * 9)


def test_checker_finds_telegrams_in_a_stream_and_counts_faults():
    c = TelegramChecker(connection_id=7, max_data_age_ms=200, watchdog_ms=150)
    stream = b"\x00\x13noise" + telegram(65535).pack() + telegram(0).pack()
    half = len(stream) // 2
    got = c.feed(stream[:half], now=0.0) + c.feed(stream[half:], now=0.01)
    assert [t.sequence for t in got] == [65535, 0]  # wraps from 65535 to 0
    assert c.faults["garbage"] == 1
    c.feed(telegram(2).pack(), now=0.02)  # sequence 1 missing
    assert c.faults["sequence"] == 1
    bad = bytearray(telegram(3).pack())
    bad[29] ^= 0xFF
    assert c.feed(bytes(bad) + telegram(3).pack(), now=0.03)[0].sequence == 3  # resync after it
    assert c.faults["crc"] == 1
    c.feed(telegram(4, data_age_ms=500).pack(), now=0.04)
    assert c.faults["data_age"] == 1
    assert not c.watchdog_expired(0.1)
    assert c.watchdog_expired(0.03 + 0.151)


def _documented_vectors() -> list[bytes]:
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "plc-telegram.md").read_text()
    return [bytes.fromhex(line) for line in text.splitlines() if line.startswith("53 46 0")]


def test_the_documented_test_vectors_decode_to_their_description():
    v1, v2 = _documented_vectors()
    a = Telegram.unpack(v1, 7)
    assert (a.version, a.persons, a.state, a.sequence, a.config_digest) == (
        1,
        0,
        SafetyState.UNKNOWN,
        65535,
        0xBEEF,
    )
    b = Telegram.unpack(v2, 7)
    assert (b.version, b.persons, b.state, b.cameras_ok) == (2, 2, SafetyState.STOP, 2)
    assert b.zone(0) is SafetyState.CLEAR
    assert b.zone(1) is SafetyState.STOP
    assert b.pack() == v2
    assert a.pack() == v1


def test_version_2_carries_the_people_count_and_version_1_keeps_byte_25_reserved():
    two = telegram(version=2, persons=3).pack()
    assert two[2] == 2
    assert two[25] == 3
    assert Telegram.unpack(two).persons == 3
    one = telegram(persons=3).pack()  # version 1 never sends it
    assert one[25] == 0
    forged = bytearray(one)
    forged[25] = 3
    forged[28:32] = struct.pack("<I", binascii.crc32(bytes(forged[:28])))
    with pytest.raises(TelegramError) as e:
        Telegram.unpack(bytes(forged))
    assert e.value.fault == "reserved"
    with pytest.raises(ValueError, match="persons"):
        telegram(version=2, persons=256).pack()
    with pytest.raises(ValueError, match="version"):
        telegram(version=3).pack()
    checker = TelegramChecker(connection_id=7)
    got = checker.feed(telegram(1).pack() + telegram(2, version=2, persons=1).pack(), 0.0)
    assert [t.version for t in got] == [1, 2]
    assert not checker.faults
