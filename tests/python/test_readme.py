"""The contract table in docs/contract.md is the one `tcu-emu dbc show --markdown`
generates; the README stays a user's page."""
import subprocess

from tcu_ref import BIN, DBC, ROOT


def test_contract_table_is_current():
    table = subprocess.run([BIN, "dbc", "show", DBC, "--markdown"], capture_output=True, text=True, check=True).stdout
    page = (ROOT / "docs" / "contract.md").read_text()
    assert table.strip() in page, "docs/contract.md is stale: regenerate with tcu-emu dbc show dbc/tcu.dbc --markdown"


def test_readme_names_both_commands():
    readme = (ROOT / "README.md").read_text()
    assert "scripts/demo.sh" in readme and "scripts/test.sh" in readme
    ci = (ROOT / ".ci" / "run").read_text()
    assert "scripts/test.sh" in ci


def test_readme_is_for_users():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.encode()) < 10_000, "figures and design notes go in docs/"
    for page in ["physics", "integrator", "strategy", "timing", "performance", "contract", "skins", "diagnostics"]:
        assert f"docs/{page}.md" in readme and (ROOT / "docs" / f"{page}.md").is_file()
