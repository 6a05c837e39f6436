"""tcu-emu simulate writes a trace that scripts/plot_trace.py draws."""
import csv
import subprocess
import sys

from tcu_ref import BIN, ROOT


def test_simulate_and_plot(tmp_path):
    out = tmp_path / "sync.csv"
    r = subprocess.run([BIN, "simulate", "--scenario", ROOT / "tests/scenarios/sync_1_2.toml", "--out", out, "--quiet"],
                       capture_output=True, text=True, check=True)
    assert "x real time" in r.stderr
    rows = list(csv.reader(out.open()))
    assert rows[0][:3] == ["t", "w_p", "w_1"] and len(rows) > 1000
    png = tmp_path / "sync.png"
    subprocess.run([sys.executable, ROOT / "scripts/plot_trace.py", out, png], check=True, capture_output=True)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_bad_scenario_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('rig = "gearbox"\nduration_s = 0.1\n[gearbox]\ngears = []\n')
    r = subprocess.run([BIN, "simulate", "--scenario", bad, "--out", tmp_path / "x.csv"], capture_output=True, text=True)
    assert r.returncode == 2 and "gearbox.gears" in r.stderr, r.stderr
