"""The simulated WT9011G4K (daq.sim.device): bytes out, commands in, on a simulated clock."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from daq.clock import SimulatedClock
from daq.sim import SimDevice, SimWorld
from daq.wit import commands as cmd
from daq.wit.decoder import Decoder


def world(seed: int = 1) -> SimWorld:
    w = SimWorld(SimulatedClock(1_000_000_000), lambda p, f: np.full(np.shape(f), 2.0 + 0j),
                 seed=seed)
    w.motor.set_frequency(3.0)
    w.motor.start()
    return w


def run(dev: SimDevice, seconds: float, step_s: float = 0.05) -> bytes:
    out = []
    for _ in range(round(seconds / step_s)):
        dev.clock.sleep(step_s)
        out.append(dev.poll())
    return b"".join(out)


def frame(type_code: int, *words: int) -> bytes:
    """A standard frame built by hand from the protocol description."""
    body = bytes((0x55, type_code)) + struct.pack("<4H", *(w & 0xFFFF for w in words))
    return body + bytes((sum(body) & 0xFF,))


def test_default_output_is_acceleration_frames_at_1600_hz_matching_the_world() -> None:
    w = world()
    dev = SimDevice(w, "forehead")
    data = run(dev, 2.0)
    dec = Decoder()
    got = dec.feed(data)
    assert set(dec.stats.frames_by_type) == {0x51}
    assert dec.stats.bytes_skipped == 0
    assert got.n_samples == pytest.approx(3200, abs=3)
    # Values are exactly the world's quantised counts, in order from the first sample.
    k0 = w.index_at("forehead", w.start_ns)
    counts = w.acc_counts("forehead", np.arange(k0, k0 + 100)).astype(np.float64)
    np.testing.assert_allclose(got.samples["ax"][:100], counts[:, 0] * 16 / 32768, atol=1e-6)
    assert got.samples["temp_c"][0] == pytest.approx(33.0)
    assert len(data) % 11 == 0


def test_register_read_reply_is_byte_exact() -> None:
    w = world()
    dev = SimDevice(w, "seat")
    dev.poll()
    dev.write(bytes.fromhex("FFAA277F00"))
    reply = dev.poll()
    ids = dev.device_id_registers
    assert reply == frame(0x5F, *ids[:4])
    dev.write(bytes.fromhex("FFAA270300"))  # RRATE, BAUD, 0x05, 0x06
    # 1600 Hz has no documented RRATE code; 921600 baud is code 9.
    assert dev.poll() == frame(0x5F, 0x00, 0x09, 0, 0)
    dev.write(bytes.fromhex("FFAA276400"))
    assert dev.poll() == frame(0x5F, 395, 0, 0, 0)
    assert len(dev.device_id) == 24


def test_command_split_across_writes_is_answered_once_complete() -> None:
    dev = SimDevice(world(), "seat")
    dev.write(bytes.fromhex("FFAA27"))
    assert dev.poll() == b""
    dev.write(bytes.fromhex("2E00"))
    assert dev.poll() == frame(0x5F, 0x5A21, 0x0107, 0, 0)


def test_writes_need_an_unlock_within_ten_seconds() -> None:
    w = world()
    dev = SimDevice(w, "plate")
    dev.write(cmd.set_rate(200))
    assert dev.register(cmd.REG_RRATE) == 0x00  # locked: ignored
    dev.write(cmd.unlock())
    w.clock.sleep(9.9)
    dev.write(cmd.set_rate(200))
    assert dev.register(cmd.REG_RRATE) == 0x0B
    w.clock.sleep(0.2)  # 10.1 s after the unlock
    dev.write(cmd.set_rate(100))
    assert dev.register(cmd.REG_RRATE) == 0x0B


def test_settings_survive_a_reboot_only_after_save() -> None:
    w = world()
    dev = SimDevice(w, "seat")
    dev.write(cmd.unlock() + cmd.set_rate(200) + cmd.reboot())
    assert dev.register(cmd.REG_RRATE) == 0x00  # back to the saved 1600 Hz
    dev.write(cmd.unlock() + cmd.set_rate(200) + cmd.save())
    dev.write(cmd.unlock() + cmd.set_rate(50) + cmd.reboot())
    assert dev.register(cmd.REG_RRATE) == 0x0B
    dev.poll()
    data = run(dev, 2.0)
    assert Decoder().feed(data).n_samples == pytest.approx(400, abs=2)


@pytest.mark.parametrize(("baud", "rsw", "expected_hz"), [
    (921600, 0x0002, 1600.0),   # acc only fits easily
    (115200, 0x0002, 800.0),    # 11 520 B/s / 11 B < 1600: every other tick
    (921600, 0x000E, 1600.0),   # acc+gyro+angle: 52.8 kB/s fits 92.16 kB/s
    (230400, 0x000E, 1600 / 3),  # 23 040 B/s / 33 B = 698 ticks/s: every third
])
def test_baud_budget_silently_reduces_the_delivered_rate(baud: int, rsw: int,
                                                         expected_hz: float) -> None:
    dev = SimDevice(world(), "seat", baud=baud, rsw=rsw)
    data = run(dev, 3.0)
    assert len(data) / 3.0 <= baud / 10
    dec = Decoder()
    n = dec.feed(data).n_samples
    assert n / 3.0 == pytest.approx(expected_hz, rel=0.01)
    n_types = bin(rsw).count("1")
    assert sum(dec.stats.frames_by_type.values()) == n * n_types
    assert dev.delivered_rate_hz() == pytest.approx(expected_hz)


def test_content_acc_gyro_angle() -> None:
    dev = SimDevice(world(), "backhead")
    dev.write(cmd.unlock() + cmd.set_content(cmd.content_rsw("acc", "gyro", "angle")))
    dev.poll()
    dec = Decoder()
    got = dec.feed(run(dev, 1.0))
    counts = dec.stats.frames_by_type
    assert set(counts) == {0x51, 0x52, 0x53}
    assert counts[0x51] == counts[0x52] == counts[0x53] == got.n_samples
    roll, pitch, _ = dev.world.angles_deg("backhead")
    assert float(np.nanmedian(got.samples["roll"])) == pytest.approx(roll, abs=0.01)
    assert float(np.nanmedian(got.samples["pitch"])) == pytest.approx(pitch, abs=0.01)


def test_packet_framing_and_its_register_reply() -> None:
    dev = SimDevice(world(), "seat", framing="packet")
    data = run(dev, 1.0)
    assert len(data) == 20 * (len(data) // 20)
    assert data[:2] == b"\x55\x61"
    assert Decoder().feed(data).n_samples == pytest.approx(1600, abs=3)
    dev.write(cmd.read_register(0x7F))
    regs = [*dev.device_id_registers, 0, 0]
    assert dev.poll() == b"\x55\x71" + struct.pack("<9H", 0x7F, *regs)


def test_drop_fault_loses_exactly_the_requested_frames() -> None:
    clean, faulty = SimDevice(world(), "plate"), SimDevice(world(), "plate")
    faulty.world.inject("drop", "plate", at_s=0.5, frames=37)
    n_clean = Decoder().feed(run(clean, 1.5)).n_samples
    n_faulty = Decoder().feed(run(faulty, 1.5)).n_samples
    assert n_clean - n_faulty == 37


def test_corrupt_fault_gives_checksum_errors_and_the_decoder_recovers() -> None:
    dev = SimDevice(world(), "seat")
    dev.world.inject("corrupt", "seat", at_s=0.3, frames=5)
    dec = Decoder()
    n = dec.feed(run(dev, 1.0)).n_samples
    assert dec.stats.checksum_errors >= 5
    assert n == pytest.approx(1600 - 5, abs=3)


def test_stall_fault_is_silence_for_its_duration() -> None:
    w = world()
    dev = SimDevice(w, "forehead")
    w.inject("stall", "forehead", at_s=1.0, duration_s=2.0)
    sizes = [len(run(dev, 0.5)) for _ in range(10)]
    assert sizes[0] > 0
    assert sizes[1] > 0
    assert sizes[2] <= 2 * 11  # ticks just before the stall, still in the adapter
    assert sizes[3] == sizes[4] == sizes[5] == 0
    assert sizes[6] > 0


def test_disconnect_fault_stops_output_and_commands() -> None:
    w = world()
    dev = SimDevice(w, "seat")
    w.inject("disconnect", "seat", at_s=0.5)
    assert dev.connected
    run(dev, 1.0)
    assert not dev.connected
    dev.write(cmd.read_register(0x7F))
    assert run(dev, 1.0) == b""


def test_decoded_bytes_carry_the_transmissibility_through_noise_and_quantisation() -> None:
    gain = 1.8 * np.exp(-0.7j)
    w = SimWorld(SimulatedClock(), lambda p, f: np.full(np.shape(f), gain), seed=8)
    w.motor.set_frequency(4.0)
    w.motor.start()
    devs = {p: SimDevice(w, p) for p in ("forehead", "backhead", "seat")}
    w.clock.sleep(3.0)  # past the ramp
    for d in devs.values():
        d.poll()
    amp = {}
    for p, d in devs.items():
        s = Decoder().feed(run(d, 10.0, step_s=0.5)).samples
        a = np.column_stack([s["ax"], s["ay"], s["az"]]).astype(np.float64)
        up = a.mean(axis=0) / np.linalg.norm(a.mean(axis=0))
        vert = a @ up - 1.0
        t = np.arange(len(vert)) / 1600.0
        basis = np.column_stack([np.cos(8 * np.pi * t), np.sin(8 * np.pi * t), np.ones_like(t)])
        coef, *_ = np.linalg.lstsq(basis, vert, rcond=None)
        amp[p] = float(np.hypot(coef[0], coef[1]))
    assert amp["forehead"] > amp["backhead"]
    # Amplitudes average to the centre of mass only approximately (nodding adds in quadrature),
    # so compare the centre of mass through the world's own split of the two patches.
    nod = w.nod_ratio * np.exp(-1j * w.nod_phase_rad)
    com_from_fore = amp["forehead"] / abs(1 + nod)
    com_from_back = amp["backhead"] / abs(1 - nod)
    for com in (com_from_fore, com_from_back):
        assert com / amp["seat"] == pytest.approx(abs(gain), rel=0.01)


def test_bandwidth_write_filters_the_output_and_reads_back() -> None:
    w = world()
    dev = SimDevice(w, "plate")
    assert dev.register(cmd.REG_BANDWIDTH) == cmd.BANDWIDTH_CODES[21]  # factory default
    quiet = Decoder().feed(run(dev, 4.0, step_s=0.5)).samples
    dev.write(cmd.unlock() + cmd.set_bandwidth(256))
    assert dev.register(cmd.REG_BANDWIDTH) == 0
    assert w.bandwidth_hz("plate") == 256.0
    wide = Decoder().feed(run(dev, 4.0, step_s=0.5)).samples

    def residual_rms_g(s: dict[str, np.ndarray]) -> float:
        # At 1.6 kHz the 3 Hz drive moves < 0.1 mg a sample: first differences are noise.
        x = np.column_stack([s["ax"], s["ay"], s["az"]])
        return float(np.std(np.diff(x, axis=0)))

    # White noise's first differences grow with its bandwidth far more than filtered noise's.
    # (The filtered side sits near the 0.49 mg quantisation step, hence a modest factor.)
    assert residual_rms_g(wide) > 2.5 * residual_rms_g(quiet)
    dev.write(cmd.reboot())  # not saved: back to the factory filter
    assert w.bandwidth_hz("plate") == 21.0
