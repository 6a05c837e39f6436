import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "python"))
from tcu_ref import BIN, DBC, ROOT  # noqa: E402

IFACE = os.environ.get("TCU_VCAN", "vcan0")
# The daemons' DTC memory goes where the tests can throw it away.
os.environ["XDG_STATE_HOME"] = os.environ.get("TCU_TEST_STATE") or __import__("tempfile").mkdtemp(prefix="tcu-state-")
# And the plant's kept configurations (the VM's home is read-only).
os.environ["XDG_CACHE_HOME"] = os.environ["XDG_STATE_HOME"]
OUT = ROOT / "target" / "vm-out"


# The plant at full mesh resolution cannot keep real time under QEMU/TCG:
# every daemon in these tests uses the coarser mesh step of vm-plant.toml.
VM_PLANT = (ROOT / "scripts" / "vm-plant.toml").read_text()


def merge_toml(base, over):
    """`over`'s tables and keys over `base`'s (flat tables of scalars, as
    the daemon's configs are), as TOML text."""
    import json
    import tomllib
    merged = tomllib.loads(base)
    for table, keys in tomllib.loads(over).items():
        merged.setdefault(table, {}).update(keys)
    lines = []
    for table, keys in merged.items():
        lines.append(f"[{table}]")
        for k, v in keys.items():
            lines.append(f"{k} = {str(v).lower() if isinstance(v, bool) else json.dumps(v)}")
    return "\n".join(lines) + "\n"


class Daemon:
    def __init__(self, *extra, config=None):
        import tempfile
        args = [str(BIN), "run", "--can", IFACE, "--dbc", str(DBC)]
        cfg = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
        cfg.write(merge_toml(VM_PLANT, pathlib.Path(config).read_text() if config else ""))
        cfg.close()
        args += ["--config", cfg.name]
        self.proc = subprocess.Popen(args + list(extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # Ready once it logs its receive set-up (start-up is slow under QEMU/TCG).
        self.head = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                break
            self.head.append(line)
            if "receiving" in line:
                break
        assert self.proc.poll() is None and self.head and "receiving" in self.head[-1], "".join(self.head)
        time.sleep(0.1)

    def stop(self):
        self.proc.send_signal(signal.SIGINT)
        out, err = self.proc.communicate(timeout=10)
        self.stderr = "".join(self.head) + err
        return self.proc.returncode, self.stderr


@pytest.fixture
def daemon_factory():
    started = []

    def make(*extra, config=None):
        d = Daemon(*extra, config=config)
        started.append(d)
        return d

    yield make
    for d in started:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()


class Candump:
    def __init__(self, path):
        self.path = path
        self.f = open(path, "w")
        self.proc = subprocess.Popen(["candump", "-L", IFACE], stdout=self.f, stderr=subprocess.DEVNULL)
        time.sleep(0.2)

    def stop(self):
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=5)
        self.f.close()
        return self.path.read_text().splitlines()


@pytest.fixture
def candump(tmp_path):
    dumps = []

    def make(name="dump.log"):
        d = Candump(tmp_path / name)
        dumps.append(d)
        return d

    yield make
    for d in dumps:
        if d.proc.poll() is None:
            d.proc.kill()
