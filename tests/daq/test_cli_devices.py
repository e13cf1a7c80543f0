"""`daq ports / probe / config / stream` through the real app."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from daq.cli import app

runner = CliRunner()


def test_stream_sim_fast_prints_health_of_four_sensors() -> None:
    res = runner.invoke(app, ["stream", "sim", "--fast", "--duration", "3"])
    assert res.exit_code == 0, res.output
    for p in ("forehead", "backhead", "seat", "plate"):
        assert p in res.output
    assert "1600/1600" in res.output
    assert "WARNING" not in res.output


def test_stream_bad_rig_file_is_a_one_line_error(tmp_path: Path) -> None:
    f = tmp_path / "rig.toml"
    f.write_text("[sensors.knee]\nurl = 'sim://seat'\n")
    res = runner.invoke(app, ["stream", str(f), "--fast", "--duration", "1"])
    assert res.exit_code == 2
    assert "sensors.knee: unknown placement" in res.output
    assert "Traceback" not in res.output


def test_probe_sim_gives_a_verdict() -> None:
    res = runner.invoke(app, ["probe", "sim://seat", "--fast", "--seconds", "2"])
    assert res.exit_code == 0, res.output
    assert "framing:   standard" in res.output
    assert "verdict: OK" in res.output
    assert "device id:" in res.output


def test_probe_finds_the_baud_of_a_mismatched_port() -> None:
    res = runner.invoke(app, ["probe", "sim://seat?baud=9600", "--fast", "--seconds", "1"])
    assert res.exit_code == 0, res.output
    assert "baud:      921600" in res.output


def test_config_verifies_by_read_back() -> None:
    res = runner.invoke(app, ["config", "sim://plate", "--rate", "200", "--bandwidth", "44",
                              "--fast"])
    assert res.exit_code == 0, res.output
    assert "rate       wrote 0x000B  read back 0x000B" in res.output
    assert "saved and verified" in res.output


def test_config_bad_values_exit_2() -> None:
    res = runner.invoke(app, ["config", "sim://plate", "--rate", "333", "--fast"])
    assert res.exit_code == 2
    assert "unsupported output rate" in res.output
    res = runner.invoke(app, ["config", "sim://plate", "--fast"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["probe", "nonsense", "--fast"])
    assert res.exit_code == 2
    assert "not a transport URL" in res.output


def test_ports_lists_without_error() -> None:
    res = runner.invoke(app, ["ports"])
    assert res.exit_code == 0, res.output


def test_stream_live_save_records_the_four_sensors(tmp_path: Path) -> None:
    from daq.live.blueprint import HEALTH, accel_path
    from tests.daq.test_live import read_rrd

    rrd = tmp_path / "out.rrd"
    res = runner.invoke(app, ["stream", "sim", "--fast", "--duration", "3",
                              "--live-save", str(rrd)])
    assert res.exit_code == 0, res.output
    rec = read_rrd(rrd)
    for p in ("forehead", "backhead", "seat", "plate"):
        t_s, accel = rec.column(accel_path(p), "Scalars:scalars")
        # about 3 s of decimated samples, and a vertical signal: the 3 Hz plate drive
        assert len(accel) > 100, p
        assert t_s[-1] - t_s[0] > 2.0, p
        _, rate = rec.column(f"{HEALTH}/{p}/delivered_hz", "Scalars:scalars")
        assert rate, p
        assert abs(rate[-1] - 1600) < 50, (p, rate)


def test_stream_bad_live_option_exits_2() -> None:
    # a short name: rich wraps long messages inside its error box
    res = runner.invoke(app, ["stream", "sim", "--fast", "--duration", "1",
                              "--live-save", "x.mcap"])
    assert res.exit_code == 2
    assert "must end in .rrd" in res.output
    assert "Traceback" not in res.output
