"""Bad settings named where they are (issue 25, item 7): an error found
against the DBC names the config file or the DBC it comes from, and the
DBC tools warn about what `run` would refuse."""
import subprocess

from tcu_ref import BIN, DBC


def run(*args, timeout=10):
    return subprocess.run([str(BIN), *map(str, args)], capture_output=True, text=True, timeout=timeout)


def test_a_bad_signal_table_entry_names_the_config_file(tmp_path):
    cfg = tmp_path / "bench.toml"
    cfg.write_text('[signals]\ngear_actual = "TCU_Status.Nope"\n')
    r = run("run", "--config", cfg, "--dbc", DBC, "--can", "socketcand://127.0.0.1:1/vcan0")
    assert r.returncode == 2, r.stderr
    assert f"{cfg}: signal table: gear_actual" in r.stderr and "has no signal Nope" in r.stderr, r.stderr


def test_tx_nodes_unknown_or_empty_name_the_config_file(tmp_path):
    cfg = tmp_path / "nodes.toml"
    cfg.write_text('[node]\ntx_nodes = ["GHOST"]\n')
    r = run("run", "--config", cfg, "--dbc", DBC, "--can", "socketcand://127.0.0.1:1/vcan0")
    assert r.returncode == 2 and f"{cfg}: tx_nodes: GHOST" in r.stderr, r.stderr
    cfg.write_text("[node]\ntx_nodes = []\n")
    r = run("run", "--config", cfg, "--dbc", DBC, "--can", "socketcand://127.0.0.1:1/vcan0")
    assert r.returncode == 2 and f"{cfg}: node.tx_nodes = []" in r.stderr, r.stderr


def test_an_unknown_e2e_profile_is_named_by_the_tools_and_refused_by_run(tmp_path):
    dbc = tmp_path / "p99.dbc"
    text = DBC.read_text()
    assert 'BA_ "E2EProfile" BO_ 288 "P11";' in text
    dbc.write_text(text.replace('BA_ "E2EProfile" BO_ 288 "P11";', 'BA_ "E2EProfile" BO_ 288 "P99";', 1))
    assert '"P99"' in dbc.read_text()
    for args in (("dbc", "show", dbc), ("dbc", "decode", dbc)):
        r = subprocess.run([str(BIN), *map(str, args)], input="", capture_output=True, text=True, timeout=10)
        assert r.returncode == 0, r.stderr
        assert f"warning: {dbc}: message TCU_Status: unknown E2E profile \"P99\"" in r.stderr, (args, r.stderr)
    r = run("run", "--dbc", dbc, "--can", "socketcand://127.0.0.1:1/vcan0")
    assert r.returncode == 2 and f"{dbc}: message TCU_Status: unknown E2E profile" in r.stderr, r.stderr


def test_a_dashboard_address_that_is_not_one_or_reaches_other_machines_is_refused(tmp_path):
    cfg = tmp_path / "dash.toml"
    bus = "socketcand://127.0.0.1:1/vcan0"
    cfg.write_text('[dashboard]\nlisten = "0.0.0.0:8080"\n')
    r = run("run", "--config", cfg, "--dbc", DBC, "--can", bus)
    assert r.returncode == 2 and "dashboard listen = \"0.0.0.0:8080\" is reachable from other machines" in r.stderr \
        and str(cfg) in r.stderr, r.stderr
    cfg.write_text('[dashboard]\nlisten = "localhost"\n')
    r = run("run", "--config", cfg, "--dbc", DBC, "--can", bus)
    assert r.returncode == 2 and "not an address and port" in r.stderr, r.stderr
    r = run("run", "--dbc", DBC, "--can", bus, "--dashboard", "10.0.0.1:8080")
    assert r.returncode == 2 and "--dashboard-allow-remote" in r.stderr, r.stderr
    cfg.write_text('[dashboard]\nlisten = "127.0.0.1:8080"\nport = 1\n')
    r = run("run", "--config", cfg, "--dbc", DBC, "--can", bus)
    assert r.returncode == 2 and "port" in r.stderr, r.stderr
