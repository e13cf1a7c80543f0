"""WIT test vectors from WitMotion's own documents and SDKs (and a few third-party captures),
each decoded by the real decoder. The sources (S1-S19 vendor, T1-T5 third party) and the
vectors V1-V23 are listed in docs/witmotion.md, "Sources and disagreements": V1 and V12 are
the vendor's verbatim bytes, V4 and V5 a third party's real captures, V6 a third party's worked
example with a wrong SUM; the others are built exactly per the cited layout (SUM = sum of
bytes 0-9). None of them came from this software's encoder or simulator."""

from __future__ import annotations

import pytest

from daq.wit import commands as cmd
from daq.wit.decoder import Decoder, RegisterReply
from daq.wit.device import device_id_from_text, device_id_text, format_device_id
from daq.wit.frames import Frames
from daq.wit.units import mag_ut


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def decode(data: bytes, *, expect: int | None = None,
           gyro_fs: float = 2000.0) -> tuple[Frames, Decoder, list[RegisterReply]]:
    dec = Decoder(gyro_fs)
    if expect is not None:
        dec.expect_read(expect)
    a, b = dec.feed(data), dec.flush()
    return Frames.concat([a.frames, b.frames]), dec, [*a.replies, *b.replies]


def one(data: bytes, gyro_fs: float = 2000.0) -> dict[str, float]:
    frames, dec, _ = decode(data, gyro_fs=gyro_fs)
    assert len(frames) == 1, dec.stats
    assert dec.stats.bytes_skipped == 0
    return {k: float(v[0]) for k, v in frames.values().items()}


def test_v1_ble_register_reply_vendor_example() -> None:
    # V1: S11 p.16 / S12 p.18, verbatim: answer to FF AA 27 3A 00 (magnetic field)
    _, _, replies = decode(h("55 71 3A 00 68 01 69 00 7A 00 00 00 00 00 00 00 00 00 00 00"))
    (r,) = replies
    assert r.first_register == 0x3A
    assert r.values[:3] == (360, 105, 122)


def test_v2_ble_packet() -> None:
    # V2: built per S11 6.1.1 (0x61: ax ay az wx wy wz roll pitch yaw)
    v = one(h("55 61 00 00 00 00 00 08 00 00 00 00 00 00 00 00 00 00 00 40"))
    assert v["az"] == pytest.approx(1.0)
    assert v["yaw"] == pytest.approx(90.0)
    assert v["ax"] == v["roll"] == v["pitch"] == 0


def test_v3_acceleration_and_temperature() -> None:
    # V3: built per S10 5.1.2 (T = r/100 on the WT901 family: D1)
    v = one(h("55 51 00 00 00 00 00 08 28 0A E0"))
    assert v["az"] == pytest.approx(1.0)
    assert v["temp_c"] == pytest.approx(26.0)


def test_v4_angle_capture_version_word() -> None:
    # V4: T2, a captured HWT101 frame; the 4th word is the version (unsigned: D3)
    v = one(h("55 53 00 00 00 00 3C F0 E4 27 DF"))
    assert v["yaw"] == pytest.approx(-22.1704, abs=1e-4)
    assert v["version"] == 10212


def test_v5_gyro_capture() -> None:
    # V5: T2, a captured frame (HWT101's word meanings differ; the layout and SUM are these)
    v = one(h("55 52 00 00 04 00 03 00 00 00 AE"))
    assert v["wy"] == pytest.approx(4 / 32768 * 2000)
    assert v["wz"] == pytest.approx(3 / 32768 * 2000)
    assert v["gyro_d3"] == 0  # kept raw: three readings of this word disagree (D2)


def test_v6_wrong_sum_is_a_checksum_error() -> None:
    # V6: T4's worked example prints SUM 0x40; the sum of its bytes 0-9 is 0x93 (D8)
    frames, dec, _ = decode(h("55 53 00 00 00 00 E8 03 00 00 40"))
    assert len(frames) == 0
    assert dec.stats.checksum_errors == 1
    assert dec.stats.bytes_skipped == 11


def test_v7_version_and_clock_registers() -> None:
    # V7: built per S1/S8, the answer to FF AA 27 2E 00; the version as the vendor's C# and
    # Java decoders show it (bit 31 of 0x2F<<16|0x2E set)
    _, _, replies = decode(h("55 5F 07 42 D2 89 18 05 11 0D 93"), expect=cmd.REG_VERSION)
    (r,) = replies
    assert r.first_register == cmd.REG_VERSION
    assert r.values == (0x4207, 0x89D2, 0x0518, 0x0D11)
    assert cmd.firmware_version(r.values[0], r.values[1]) == "10057.2.7"
    assert cmd.firmware_version(0x27E4, 0x0000) == "10212"  # bit 31 clear: 0x2E in decimal


def test_v8_signed_words() -> None:
    # V8: built per S10 (signed words; S3's unsigned read would give 649.86 °C)
    v = one(h("55 51 F0 FF 20 00 00 F8 DA FD 84"))
    assert v["ax"] == pytest.approx(-0.0078125)
    assert v["ay"] == pytest.approx(0.015625)
    assert v["az"] == pytest.approx(-1.0)
    assert v["temp_c"] == pytest.approx(-5.50)


def test_v9_longitude_latitude() -> None:
    # V9: built per S10 5.1.8, NMEA ddmm.mmmmm x 1e5 split at 1e7 (D6)
    v = one(h("55 57 B9 11 B0 43 39 F3 4D 0D EF"))
    assert v["lon_deg"] == pytest.approx(113.9353908, abs=1e-7)
    assert v["lat_deg"] == pytest.approx(22.5353908, abs=1e-7)


def test_v10_time() -> None:
    # V10: built per the WT901SDCL datasheet 6.1.1 / S17
    v = one(h("55 50 18 05 11 0D 2D 1E FA 00 25"))
    assert (v["year"], v["month"], v["day"]) == (2024, 5, 17)
    assert (v["hour"], v["minute"], v["second"], v["ms"]) == (13, 45, 30, 250)


def test_v11_pressure_and_height() -> None:
    # V11: built per S10 5.1.7 (int32 Pa, int32 cm)
    v = one(h("55 56 CD 8B 01 00 39 30 00 00 6D"))
    assert v["pressure_pa"] == 101325
    assert v["height_m"] == pytest.approx(123.45)


def test_v12_another_products_28_byte_packet_is_seen_as_skipped_bytes() -> None:
    # V12: S16 verbatim, a WTVB01-BT50's 28-byte 0x61 (another product). The decoder takes its
    # first 20 bytes for a packet and skips 8: the share of skipped bytes is what `daq check`
    # judges (its identity step fails a stream that skips a steady share of its bytes).
    pkt = h("55 61 11 00 16 00 02 00 02 00 00 00 01 00 E6 0A 43 00 47 00 0A 00 25 00 25 00 "
            "25 00")
    _, dec, _ = decode(pkt * 20)
    assert dec.stats.bytes_skipped >= 8 * 19
    assert dec.stats.bytes_skipped / dec.stats.bytes_seen > 0.25


def test_v13_device_id_as_hex_and_as_the_vendors_serial_number() -> None:
    # V13: built per S8 (registers 0x7F-0x84 as 12 bytes, each register little-endian, as text)
    _, _, ble = decode(h("55 71 7F 00 57 54 39 30 31 31 30 30 30 30 30 31 00 00 00 00"))
    _, _, ser = decode(h("55 5F 57 54 39 30 31 31 30 30 8A"), expect=cmd.REG_DEVICE_ID)
    assert ble[0].values[:4] == ser[0].values == (0x5457, 0x3039, 0x3131, 0x3030)
    hex_id = format_device_id([*ble[0].values[:6]])
    assert hex_id == "545730393131303030303130"
    assert device_id_text(hex_id) == "WT9011000001"
    assert device_id_from_text("WT9011000001") == hex_id
    assert device_id_text("CBF109F239BCC6F19078CC96") is None  # not printable: hex only


def test_v14_gsa() -> None:
    # V14: built per S4 (DOP / 100)
    v = one(h("55 5A 09 00 7B 00 5F 00 4E 00 E0"))
    assert (v["sats"], v["pdop"], v["hdop"], v["vdop"]) == pytest.approx((9, 1.23, 0.95, 0.78))


def test_v15_gps_height_yaw_speed() -> None:
    # V15: built per S10 5.1.9; yaw /100 as S3 (the datasheet's /10 is unconfirmed: D7)
    v = one(h("55 58 69 00 D2 04 94 8E 00 00 0E"))
    assert v["gps_height_m"] == pytest.approx(10.5)
    assert v["gps_yaw_deg"] == pytest.approx(12.34)
    assert v["gps_speed_kmh"] == pytest.approx(36.5)


def test_v16_battery_reply() -> None:
    # V16: built per S8 (BLE parts: 0x64 in centivolts; 396 = 3.96 V = 100 %)
    _, _, replies = decode(h("55 71 64 00 8C 01" + " 00" * 14))
    assert replies[0].first_register == cmd.REG_BATTERY
    assert replies[0].values[0] / 100 == pytest.approx(3.96)


def test_v17_quaternion_reply() -> None:
    # V17: built per S12 p.19 (0x71 read of q0 at 0x51)
    _, _, replies = decode(h("55 71 51 00 FF 7F" + " 00" * 14))
    assert replies[0].first_register == cmd.REG_QUATERNION
    assert replies[0].values[0] / 32768 == pytest.approx(0.99997, abs=1e-5)


def test_v18_pitch_just_beyond_90_is_kept() -> None:
    # V18: built, pitch raw 16385 (90.005°): a firmware rounding near ±90° is not dropped
    v = one(h("55 61 00 00 00 00 00 08 00 00 00 00 00 00 00 00 01 40 00 00"))
    assert v["pitch"] == pytest.approx(90.0055, abs=1e-4)


def test_v19_pitch_minus_90() -> None:
    # V19: built per S10 5.1.4 / S15 (pitch range ±90°)
    v = one(h("55 61 00 00 00 00 00 08 00 00 00 00 00 00 00 00 00 C0 00 00"))
    assert v["pitch"] == pytest.approx(-90.0)


def test_v20_magnetometer_and_its_scale() -> None:
    # V20: built per S10 5.1.5; µT by register 0x72's type (S9; D5)
    v = one(h("55 54 68 01 69 00 86 FF 28 0A 32"))
    assert (v["hx"], v["hy"], v["hz"]) == (360, 105, -122)
    assert v["temp_c"] == pytest.approx(26.0)
    assert mag_ut(360, 2) == pytest.approx(54.0)  # type 2: 0.15 µT per count
    assert mag_ut(150, 6) == pytest.approx(1.0)
    assert mag_ut(360, 1) is None


def test_v21_quaternion_frame() -> None:
    # V21: built per S10 5.1.10
    v = one(h("55 59 FF 7F 00 00 00 C0 00 00 EC"))
    assert v["q0"] == pytest.approx(0.99997, abs=1e-5)
    assert v["q2"] == pytest.approx(-0.5)


def test_v22_port_status() -> None:
    # V22: built per S10 5.1.6 (unsigned words)
    v = one(h("55 55 FF 03 00 00 01 00 DC 05 8E"))
    assert (v["port0"], v["port1"], v["port2"], v["port3"]) == (1023, 0, 1, 1500)


@pytest.mark.parametrize(("gyro_fs", "wx"), [(2000.0, 1000.0), (4000.0, 2000.0)])
def test_v23_gyro_full_scale(gyro_fs: float, wx: float) -> None:
    # V23: built per S10 5.1.3 (2000 °/s in every vendor source; 4000 is a setting only)
    v = one(h("55 52 00 40 00 C0 00 00 00 00 A7"), gyro_fs=gyro_fs)
    assert v["wx"] == pytest.approx(wx)
    assert v["wy"] == pytest.approx(-wx)


def test_a_valid_frame_of_an_unnamed_type_is_not_skipped_bytes() -> None:
    # S1 consumes any TYPE with a valid SUM; 0x5B-0x5E are kept as frames without columns
    body = bytes([0x55, 0x5C, 1, 2, 3, 4, 5, 6, 7, 8])
    frames, dec, _ = decode(body + bytes([sum(body) & 0xFF]))
    assert list(frames.type) == [0x5C]
    assert dec.stats.bytes_skipped == 0
    assert frames.values() == {}
