"""``sim://PLACEMENT`` transport on a simulated clock."""

from __future__ import annotations

import numpy as np
import pytest

from daq.clock import SimulatedClock
from daq.sim import SimWorld
from daq.sim.transport import MAX_READ_BYTES, SimTransport, Simulator
from daq.transports import TransportError, open_transport
from daq.wit import commands as cmd
from daq.wit.decoder import Decoder


def make() -> tuple[SimulatedClock, SimWorld, Simulator]:
    clock = SimulatedClock()
    w = SimWorld(clock, lambda p, f: np.ones(np.shape(f), dtype=complex), seed=4)
    w.motor.set_frequency(2.0)
    w.motor.start()
    return clock, w, Simulator(w)


def test_reads_are_stamped_sized_and_tile_the_stream() -> None:
    clock, _w, sim = make()
    tr = open_transport("sim://plate", clock, sim=sim)
    assert isinstance(tr, SimTransport)
    assert tr.connected
    reads: list[tuple[int, bytes]] = []
    for step in (0.01, 0.5, 0.002, 1.0):
        clock.sleep(step)
        got = tr.read(0.0)
        # each read is stamped when its last frame arrived (about 1 ms after it was due)
        stamps = [t for t, _ in got]
        assert stamps == sorted(stamps)
        assert all(t <= clock.now_ns() for t in stamps)
        assert not reads or stamps[0] > reads[-1][0]
        assert all(0 < len(b) <= MAX_READ_BYTES for _, b in got)
        reads += got
    assert len(reads) > 4  # the 1 s read came in several buffer-sized pieces
    # ...read as they filled: about 4096 B / (11 B x 1600 Hz) = 0.23 s apart
    gaps = np.diff([t for t, _ in reads[-5:]]) / 1e9
    assert gaps[:-1] == pytest.approx((MAX_READ_BYTES // 11) / 1600, abs=0.002)
    assert 0 < clock.now_ns() - reads[-1][0] < 0.002e9
    assert all(len(b) % 11 == 0 for _, b in reads)  # reads end on whole frames
    dec = Decoder()
    n = dec.feed(b"".join(b for _, b in reads)).n_samples
    assert n == pytest.approx(1.512 * 1600, abs=3)
    assert dec.stats.bytes_skipped == 0


def test_read_waits_on_the_clock_when_nothing_is_due() -> None:
    clock, _w, sim = make()
    tr = open_transport("sim://seat", clock, sim=sim)
    tr.read(0.0)
    t0 = clock.now_ns()
    got = tr.read(0.1)
    assert got
    assert 0 < clock.now_ns() - t0 <= 0.1e9


def test_write_goes_to_the_device_and_the_reply_comes_back() -> None:
    clock, _w, sim = make()
    tr = open_transport("sim://backhead", clock, sim=sim)
    clock.sleep(0.1)
    tr.read(0.0)
    tr.write(cmd.read_register(cmd.REG_DEVICE_ID))
    dec = Decoder()
    dec.expect_read(cmd.REG_DEVICE_ID)
    replies = dec.feed(b"".join(b for _, b in tr.read(0.0))).replies
    assert [r.values for r in replies] == [sim.devices["backhead"].device_id_registers[:4]]
    # A second opener of the same URL shares the device.
    again = open_transport("sim://backhead", clock, sim=sim)
    assert isinstance(again, SimTransport)
    assert isinstance(tr, SimTransport)
    assert again.device is tr.device


def test_host_baud_mismatch_gives_garbage() -> None:
    clock, _w, sim = make()
    tr = open_transport("sim://seat?baud=115200", clock, sim=sim)
    clock.sleep(1.0)
    dec = Decoder()
    assert dec.feed(b"".join(b for _, b in tr.read(0.0))).n_samples == 0
    tr.set_baud(921600)
    clock.sleep(0.5)
    assert dec.feed(b"".join(b for _, b in tr.read(0.0))).n_samples > 700


def test_disconnect_and_close() -> None:
    clock, w, sim = make()
    tr = open_transport("sim://forehead", clock, sim=sim)
    w.inject("disconnect", "forehead", duration_s=1.0)
    assert not tr.connected
    with pytest.raises(TransportError, match="disconnected"):
        tr.reopen()
    clock.sleep(1.5)
    assert tr.connected
    tr.close()
    assert not tr.connected
    with pytest.raises(TransportError, match="closed"):
        tr.read(0.0)


@pytest.mark.parametrize("url", ["sim://nose", "sim://seat?colour=red",
                                 "sim://seat?framing=morse", "sim://seat?baud=fast"])
def test_bad_urls_are_refused_with_a_reason(url: str) -> None:
    clock, _w, sim = make()
    with pytest.raises(TransportError, match=r"sim://"):
        open_transport(url, clock, sim=sim)
