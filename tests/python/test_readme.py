"""The README's CAN contract table is the one `tcu-emu dbc show --markdown` generates."""
import subprocess

from tcu_ref import BIN, DBC, ROOT


def test_contract_table_is_current():
    table = subprocess.run([BIN, "dbc", "show", DBC, "--markdown"], capture_output=True, text=True, check=True).stdout
    readme = (ROOT / "README.md").read_text()
    assert table.strip() in readme, "README's contract table is stale: regenerate with tcu-emu dbc show dbc/tcu.dbc --markdown"


def test_readme_names_both_commands():
    readme = (ROOT / "README.md").read_text()
    assert "scripts/demo.sh" in readme and "scripts/test.sh" in readme
    ci = (ROOT / ".ci" / "run").read_text()
    assert "scripts/test.sh" in ci
