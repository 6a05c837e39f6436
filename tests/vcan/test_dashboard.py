"""The dashboard (issue 27) in a real browser: Debian's chromium driven by
selenium (chromium-driver, headless), on a TCU + ECM + driver on the bus
(natively over the socketcand hub), the bus read by python-can's own
socketcand interface and decoded by cantools. Skipped, and said so, where
chromium or chromedriver is missing (scripts/setup.sh installs them)."""
import json
import shutil
import socket
import subprocess as sp
import threading
import time
import urllib.error
import urllib.request

import pytest

from conftest import IFACE, OUT, VM_PLANT, merge_toml, open_bus
from tcu_ref import BIN, DBC, ROOT, read_until, rest_of

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
HAVE_BROWSER = shutil.which(CHROMIUM) is not None and shutil.which(CHROMEDRIVER) is not None


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def browser(tmp_path, name="profile"):
    """Headless chromium, no network of its own (no background requests,
    no first-run), its requests logged (to find any to another host)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    o = webdriver.ChromeOptions()
    o.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
              "--no-first-run", "--disable-background-networking", "--disable-component-update",
              "--disable-sync", "--window-size=1280,2100", f"--user-data-dir={tmp_path / name}"):
        o.add_argument(a)
    o.set_capability("goog:loggingPrefs", {"performance": "ALL"})
    return webdriver.Chrome(options=o, service=Service(CHROMEDRIVER))


class Bench:
    """TCU (with its dashboard on a free port) + ECM + driver on the bus."""

    def __init__(self, tmp_path, cycle="launch.toml"):
        cfg = tmp_path / "tcu.toml"
        cfg.write_text(merge_toml(VM_PLANT, ""))
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.tcu = sp.Popen([str(BIN), "run", "--can", IFACE, "--dbc", str(DBC), "--config", str(cfg),
                             "--dashboard", f"127.0.0.1:{self.port}"], stderr=sp.PIPE, text=True)
        self.head = read_until(self.tcu, "receiving", 30)
        line = next(l for l in self.head if "dashboard on" in l)
        self.token = line.split("the token ")[1].split(":")[0]
        self.ecm = sp.Popen([str(BIN), "ecm", "--can", IFACE, "--dbc", str(DBC)], stderr=sp.PIPE, text=True)
        time.sleep(0.3)
        self.drv = sp.Popen([str(BIN), "drive", "--can", IFACE, "--dbc", str(DBC),
                             "--cycle", str(ROOT / "tests" / "cycles" / cycle)], stdout=sp.DEVNULL,
                            stderr=sp.DEVNULL)

    def stop(self):
        for p in (self.drv, self.ecm, self.tcu):
            if p.poll() is None:
                p.send_signal(2)
        self.ecm.communicate(timeout=20)
        self.drv.wait(timeout=20)
        err = "".join(self.head) + rest_of(self.tcu)
        (OUT / "dashboard_tcu.log").write_text(err)
        return err


class Status:
    """TCU_Status frames on the bus, by python-can's socketcand (or
    socketcan) interface, decoded by cantools: (monotonic time, gear)."""

    def __init__(self):
        import cantools
        self.db = cantools.database.load_file(str(DBC))
        self.msg = self.db.get_message_by_name("TCU_Status")
        self.frames = []
        self.bus = open_bus()
        self.stopping = False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stopping:
            m = self.bus.recv(timeout=0.1)
            if m is not None and m.arbitration_id == self.msg.frame_id:
                g = self.msg.decode(m.data, decode_choices=False)["GearActual"]
                self.frames.append((time.monotonic(), int(g)))

    def between(self, a, b):
        return [f for f in self.frames if a <= f[0] <= b]

    def close(self):
        self.stopping = True
        self.thread.join(2)
        self.bus.shutdown()


def post(url, path, body=b"", token=None, origin=None):
    req = urllib.request.Request(url + path, data=body, method="POST")
    if token:
        req.add_header("x-tcu-token", token)
    if origin:
        req.add_header("Origin", origin)
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def page_values(d):
    return d.execute_script(
        "return Array.from(document.querySelectorAll('[data-signal]'))"
        ".filter(e => e.dataset.value !== undefined && e.dataset.value !== '')"
        ".map(e => [e.dataset.signal, e.dataset.value]);")


@pytest.mark.skipif(not HAVE_BROWSER, reason="chromium and chromedriver are not installed (scripts/setup.sh installs them)")
def test_the_dashboard_in_chromium_shows_the_tcu_live_and_steers_it(tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait
    bench = Bench(tmp_path)
    status = Status()
    d = browser(tmp_path)
    try:
        # Loads, and shows live values, in under 2 s.
        t0 = time.monotonic()
        d.get(f"{bench.url}/?token={bench.token}")
        WebDriverWait(d, 5, poll_frequency=0.02).until(
            lambda d: d.find_element(By.CSS_SELECTOR, '[data-signal="Strategy.Gear"]').get_attribute("data-value"))
        load_s = time.monotonic() - t0
        print(f"\npage loaded with live values in {load_s * 1e3:.0f} ms")
        assert load_s < 2.0, load_s
        assert "?token" not in d.current_url, "the token is taken out of the address bar"
        # At least 8 values, and at least 3 of them change within 2 s while driving.
        time.sleep(1.0)
        first = dict(page_values(d))
        time.sleep(2.0)
        second = dict(page_values(d))
        changed = sorted(k for k in first if second.get(k) != first[k])
        print(f"data-signal values: {len(first)}; changed within 2 s: {len(changed)} ({', '.join(changed[:8])}, ...)")
        assert len(first) >= 8, first
        assert len(changed) >= 3, (first, second)
        # The gear shown is TCU_Status.GearActual within 100 ms, through shifts.
        worst, reads, shown = 0.0, 0, set()
        end = time.monotonic() + 12.0
        while time.monotonic() < end:
            g = d.execute_script("return document.querySelector('[data-signal=\"Strategy.Gear\"]').dataset.value")
            t = time.monotonic()
            g = int(float(g))
            shown.add(g)
            reads += 1
            # The bus's gear last before t; if it differs, how long ago the
            # bus last carried the value shown.
            before = [f for f in status.frames if f[0] <= t]
            if before and before[-1][1] != g:
                last = max((f[0] for f in before if f[1] == g), default=None)
                lag = t - last if last is not None else float("inf")
                worst = max(worst, lag)
            time.sleep(0.03)
        print(f"gear on the page vs TCU_Status.GearActual: {reads} reads, gears {sorted(shown)}, worst lag {worst * 1e3:.0f} ms")
        assert len(shown) >= 2, "the drive shifted while the page was read"
        assert worst <= 0.100, worst
        # "stop TCU_Status" with the token stops the frame; "clear" restores it.
        d.find_element(By.ID, "stop-TCU_Status").click()
        WebDriverWait(d, 3).until(lambda d: d.find_element(By.ID, "reply").text.startswith("200"))
        t_stop = time.monotonic()
        time.sleep(1.0)
        stopped = status.between(t_stop + 0.1, t_stop + 1.0)
        d.find_element(By.ID, "clear-TCU_Status").click()
        WebDriverWait(d, 3).until(lambda d: "cleared" in d.find_element(By.ID, "reply").text)
        t_clear = time.monotonic()
        time.sleep(0.6)
        back = status.between(t_clear + 0.1, t_clear + 0.6)
        print(f"TCU_Status frames: {len(stopped)} in the 0.9 s after stop, {len(back)} in the 0.5 s after clear")
        assert not stopped, stopped[:3]
        assert len(back) >= 40, len(back)
        # The same click without the token is refused, and changes nothing.
        d.execute_script("document.getElementById('token').value = ''")
        d.find_element(By.ID, "stop-TCU_Status").click()
        WebDriverWait(d, 3).until(lambda d: d.find_element(By.ID, "reply").text.startswith("403"))
        t_ref = time.monotonic()
        time.sleep(0.5)
        assert len(status.between(t_ref, t_ref + 0.5)) >= 40, "a refused write stops nothing"
        # From a script: no token, a wrong one, or another site's page: 403.
        assert post(bench.url, "/api/inject", b"stop TCU_Status")[0] == 403
        assert post(bench.url, "/api/inject", b"stop TCU_Status", token="0" * 32)[0] == 403
        assert post(bench.url, "/api/clear-dtc", token=bench.token, origin="http://evil.example")[0] == 403
        # Bad input with the token: named, and nothing done (no driver started).
        code, reply = post(bench.url, "/api/inject", b"no-such-command", token=bench.token)
        assert code == 400 and "error" in reply, (code, reply)
        code, reply = post(bench.url, "/api/drive", b"{not json", token=bench.token)
        assert code == 400 and "not a drive request" in reply, (code, reply)
        code, reply = post(bench.url, "/api/drive", b'{"pedal_pct": 150}', token=bench.token)
        assert code == 400 and "pedal_pct = 150" in reply, (code, reply)
        assert "driven from this page" not in d.find_element(By.ID, "driving").text
        # The page asked nothing of any other host.
        hosts = set()
        for entry in d.get_log("performance"):
            m = json.loads(entry["message"])["message"]
            if m["method"] == "Network.requestWillBeSent":
                u = m["params"]["request"]["url"]
                # The browser's own pages (chrome://, its new tab) are not the page's.
                if u.split(":")[0] in ("http", "https", "ws", "wss"):
                    hosts.add(u.split("/")[2])
        print(f"hosts the page reached: {sorted(hosts)}")
        assert hosts == {f"127.0.0.1:{bench.port}"}, hosts
        # The last shift's plot, and a screenshot that is not blank.
        WebDriverWait(d, 5).until(lambda d: d.find_element(By.ID, "shift").get_attribute("data-shift"))
        shot = ROOT / "target" / "dashboard.png"
        d.save_screenshot(str(shot))
        from PIL import Image
        img = Image.open(shot).convert("RGB")
        colours = len(img.resize((320, 425)).getcolors(maxcolors=1 << 20) or [])
        print(f"screenshot {shot}: {shot.stat().st_size} bytes, {img.size[0]}x{img.size[1]}, {colours} colours")
        assert shot.stat().st_size > 30_000 and colours > 50, (shot.stat().st_size, colours)
    finally:
        d.quit()
        status.close()
        err = bench.stop()
    assert "dashboard: write refused" in err


@pytest.mark.skipif(not HAVE_BROWSER, reason="chromium and chromedriver are not installed (scripts/setup.sh installs them)")
def test_the_page_drives_the_tcu_with_its_own_e2e_frames(tmp_path):
    """No driver tool on the bus: the page's selector and pedal, sent as
    DRV_* frames with their E2E, are taken by the TCU (received, VALID),
    which leaves P for D and moves off; a second TCU on the same port only
    warns that it has no dashboard."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait
    cfg = tmp_path / "tcu.toml"
    cfg.write_text(merge_toml(VM_PLANT, ""))
    port = free_port()
    tcu = sp.Popen([str(BIN), "run", "--can", IFACE, "--dbc", str(DBC), "--config", str(cfg),
                    "--dashboard", f"127.0.0.1:{port}"], stderr=sp.PIPE, text=True)
    head = read_until(tcu, "receiving", 30)
    token = next(l for l in head if "dashboard on" in l).split("the token ")[1].split(":")[0]
    # A second start on the same port (on a bus of its own: no server there,
    # an outage it runs through) says it has no dashboard, and runs.
    second = sp.Popen([str(BIN), "run", "--can", f"socketcand://127.0.0.1:{free_port()}/vcan0", "--dbc", str(DBC),
                       "--config", str(cfg), "--dashboard", f"127.0.0.1:{port}"], stderr=sp.PIPE, text=True)
    second_head = "".join(read_until(second, "receiving", 30))
    second.send_signal(2)
    second_err = second_head + rest_of(second)
    assert "the dashboard is off: cannot listen on" in second_err, second_err[-2000:]
    assert second.returncode == 0, second_err[-2000:]
    ecm = sp.Popen([str(BIN), "ecm", "--can", IFACE, "--dbc", str(DBC)], stderr=sp.PIPE, text=True)
    d = browser(tmp_path)
    try:
        d.get(f"http://127.0.0.1:{port}/?token={token}")
        WebDriverWait(d, 5).until(
            lambda d: d.find_element(By.CSS_SELECTOR, '[data-signal="Strategy.Selector"]').get_attribute("data-value"))
        d.find_element(By.CSS_SELECTOR, '[data-selector="D"]').click()
        WebDriverWait(d, 3).until(lambda d: d.find_element(By.ID, "reply").text.startswith("200"))
        d.execute_script("const p = document.getElementById('pedal'); p.value = 40; p.dispatchEvent(new Event('change'))")
        WebDriverWait(d, 10, poll_frequency=0.1).until(
            lambda d: float(d.find_element(By.CSS_SELECTOR, '[data-signal="Plant.VehicleSpeed_kmh"]')
                            .get_attribute("data-value") or 0) > 5.0)
        sel = d.find_element(By.CSS_SELECTOR, '[data-signal="Strategy.Selector"]').text
        rx = d.find_element(By.CSS_SELECTOR, '[data-signal="Rx.DRV_Controls.Received"]').get_attribute("data-value")
        e2e = d.find_element(By.CSS_SELECTOR, "#rx").text
        print(f"\ndriven from the page: selector {sel}, DRV_Controls received {rx}; the rx table:\n{e2e}")
        assert sel == "D", sel
        # DRV_Controls' cycle is 100 ms: a second of driving.
        assert float(rx) >= 5, rx
        assert "DRV_Controls VALID" in e2e, e2e
        assert "driven from this page" in d.find_element(By.ID, "driving").text
        # "release": the page's driver stops sending; the TCU finds DRV_Controls missing.
        timeouts = lambda: float(d.find_element(  # noqa: E731
            By.CSS_SELECTOR, '[data-signal="Rx.DRV_Controls.Timeouts"]').get_attribute("data-value"))
        before = timeouts()
        d.find_element(By.ID, "release").click()
        WebDriverWait(d, 3).until(lambda d: "released" in d.find_element(By.ID, "reply").text)
        WebDriverWait(d, 3, poll_frequency=0.05).until(lambda d: d.find_element(By.ID, "driving").text == "")
        WebDriverWait(d, 3, poll_frequency=0.05).until(lambda d: timeouts() > before)
        print(f"released: DRV_Controls timeouts {before:.0f} -> {timeouts():.0f}")
    finally:
        d.quit()
        ecm.send_signal(2)
        tcu.send_signal(2)
        ecm.communicate(timeout=20)
        err = "".join(head) + rest_of(tcu)
        (OUT / "dashboard_drive_tcu.log").write_text(err)
    assert "driving from the page now" in err and "the page's driver released" in err
    assert "selector P -> D" in err or "selector N -> D" in err, err[-3000:]
