// tcu-emu dashboard: the registry's signals live from the daemon's event
// stream (/api/stream), plots on canvas, writes with the start-up token.
// No library, no request to another host.
"use strict";

const RPM = 60 / (2 * Math.PI);
const WINDOW_S = 20;
const PLOTTED = ["Plant.w_e_rad_s", "Plant.w_p_rad_s", "Plant.w_s_geared_rad_s", "Strategy.w_oby_rad_s"];
const COLORS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd"];
const DTC_BITS = ["testFailed", "testFailedThisOperationCycle", "pendingDTC", "confirmedDTC",
  "testNotCompletedSinceLastClear", "testFailedSinceLastClear", "testNotCompletedThisOperationCycle",
  "warningIndicatorRequested"];

let signals = [];
const index = new Map();
const trail = [];
let lastShiftCount = -1;

const $ = (id) => document.getElementById(id);

// The token: from ?token= once (then out of the address bar), else typed.
(function token() {
  const url = new URL(location.href);
  const t = url.searchParams.get("token");
  if (t) {
    sessionStorage.setItem("tcu-token", t);
    url.searchParams.delete("token");
    history.replaceState(null, "", url.pathname);
  }
  $("token").value = sessionStorage.getItem("tcu-token") || "";
  $("token").addEventListener("change", () => sessionStorage.setItem("tcu-token", $("token").value));
})();

function text(sig, v) {
  if (v === null || v === undefined || Number.isNaN(v)) return "-";
  if (sig && sig.states.length) {
    const s = sig.states.find(([k]) => k === Math.round(v));
    return s ? s[1] : String(Math.round(v));
  }
  if (Number.isInteger(v)) return String(v);
  const a = Math.abs(v);
  return a >= 100 ? v.toFixed(0) : a >= 10 ? v.toFixed(1) : v.toFixed(2);
}

function cell(row, value, cls) {
  const td = row.insertCell();
  td.textContent = value;
  if (cls) td.className = cls;
  return td;
}

// Rows kept by key (a message's name): made once (their buttons stay
// clickable), their cells filled at each update.
function fillTable(id, rows, make, fill, key) {
  const body = $(id).tBodies[0];
  if (!key) {
    body.replaceChildren();
    for (const r of rows) { const row = body.insertRow(); make(row, r); fill(row, r); }
    return;
  }
  const seen = new Set();
  for (const r of rows) {
    const k = key(r);
    seen.add(k);
    let row = Array.from(body.rows).find((x) => x.dataset.key === k);
    if (!row) { row = body.insertRow(); row.dataset.key = k; make(row, r); }
    fill(row, r);
  }
  for (const row of Array.from(body.rows)) if (!seen.has(row.dataset.key)) row.remove();
}

function put(td, value, signal, bad) {
  td.textContent = value;
  td.className = bad ? "fault" : "";
  if (signal) { td.dataset.signal = signal; td.dataset.value = String(value); }
}

function update(msg) {
  const snap = msg.snapshot;
  if (!snap || !snap.values) return;
  $("driving").textContent = msg.driving ? "driven from this page" : "";
  for (const el of document.querySelectorAll("[data-signal]")) {
    const name = el.dataset.signal;
    let v;
    if (name === "Node.Time_s") v = snap.t_s;
    else if (name === "Shifts.Count") v = snap.shift_count;
    else if (index.has(name)) v = snap.values[index.get(name)];
    else continue;
    el.dataset.value = v === null ? "" : String(v);
    el.textContent = index.has(name) ? text(signals[index.get(name)], v) : text(null, v);
  }
  const limp = snap.values[index.get("Strategy.LimpHome")];
  document.querySelector('[data-signal="Strategy.LimpHome"]').className = limp ? "fault" : "";
  // w_oby only while a shift runs (it is the target of phase II and III).
  const shifting = snap.values[index.get("Strategy.Phase")] > 0;
  trail.push([snap.t_s, ...PLOTTED.map((n) => (!index.has(n) || (n === "Strategy.w_oby_rad_s" && !shifting)
    ? null : snap.values[index.get(n)] * RPM))]);
  while (trail.length && trail[0][0] < snap.t_s - WINDOW_S) trail.shift();
  drawLive();
  fillTable("tx", snap.tx, (row, m) => {
    for (let k = 0; k < 6; k++) row.insertCell();
    row.cells[0].textContent = m.name;
    row.cells[0].style.textAlign = "left";
    const td = row.insertCell();
    const stop = document.createElement("button");
    stop.id = `stop-${m.name}`;
    stop.textContent = `stop ${m.name}`;
    stop.onclick = () => inject(`stop ${m.name}`);
    const clear = document.createElement("button");
    clear.id = `clear-${m.name}`;
    clear.textContent = "clear";
    clear.onclick = () => inject(`clear ${m.name}`);
    td.append(stop, clear);
  }, (row, m) => {
    [["Sent", m.sent], ["Late", m.late], ["Refused", m.refused], ["Injected", m.injected]].forEach(([k, v], i) =>
      put(row.cells[i + 1], v, `Tx.${m.name}.${k}`, k !== "Sent" && v > 0));
    put(row.cells[5], m.faults, null, true);
  }, (m) => m.name);
  fillTable("rx", snap.rx, (row, m) => {
    for (let k = 0; k < 6; k++) row.insertCell();
    row.cells[0].textContent = m.name;
    row.cells[0].style.textAlign = "left";
  }, (row, m) => {
    put(row.cells[1], m.e2e || "-", m.e2e ? `Rx.${m.name}.E2eState` : null, m.e2e && m.e2e !== "VALID");
    put(row.cells[2], m.received, `Rx.${m.name}.Received`);
    put(row.cells[3], m.dropped, `Rx.${m.name}.Dropped`, m.dropped > 0);
    put(row.cells[4], m.timeouts, `Rx.${m.name}.Timeouts`, m.timeouts > 0);
    put(row.cells[5], m.fault, null, true);
  }, (m) => m.name);
  fillTable("dtcs", snap.dtcs, () => {}, (row, d) => {
    cell(row, "0x" + d.code.toString(16).toUpperCase().padStart(6, "0"));
    cell(row, d.name).style.textAlign = "left";
    cell(row, "0x" + d.status.toString(16).toUpperCase().padStart(2, "0"), d.status & 1 ? "fault" : "");
    cell(row, DTC_BITS.filter((_, k) => d.status & (1 << k)).join(", ")).style.textAlign = "left";
    cell(row, d.occurrences);
  });
  fillTable("shifts", snap.shifts.slice().reverse(), () => {}, (row, s) => {
    cell(row, `${s.from} \u2192 ${s.to}`);
    cell(row, s.start_s.toFixed(2));
    cell(row, s.duration_ms.toFixed(0));
    for (const p of s.phase_ms) cell(row, p.toFixed(0));
    cell(row, s.time_limits.join(", "), "fault");
    cell(row, s.end_slip_rpm.toFixed(0));
    cell(row, s.clutch_energy_j.toFixed(0));
  });
  if (snap.shift_count !== lastShiftCount) {
    lastShiftCount = snap.shift_count;
    // Its trace comes once its post-roll is recorded.
    setTimeout(() => fetch("/api/last-shift").then((r) => r.json()).then(drawShift), 300);
  }
}

function axes(ctx, w, h, [t0, t1], [y0, y1], unit) {
  ctx.clearRect(0, 0, w, h);
  ctx.strokeStyle = "#ddd";
  ctx.fillStyle = "#666";
  ctx.font = "11px sans-serif";
  for (let k = 0; k <= 4; k++) {
    const y = h - 20 - (k / 4) * (h - 30);
    ctx.beginPath(); ctx.moveTo(40, y); ctx.lineTo(w, y); ctx.stroke();
    ctx.fillText((y0 + (k / 4) * (y1 - y0)).toFixed(0), 2, y + 4);
  }
  ctx.fillText(`${(t1 - t0).toFixed(1)} s ${unit}`, w - 90, h - 4);
  return {
    x: (t) => 40 + ((t - t0) / (t1 - t0 || 1)) * (w - 45),
    y: (v) => h - 20 - ((v - y0) / (y1 - y0 || 1)) * (h - 30),
  };
}

function range(rows, from) {
  let lo = Infinity, hi = -Infinity;
  for (const r of rows) for (const v of r.slice(from)) if (v !== null && Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!Number.isFinite(lo)) return [0, 1];
  const pad = (hi - lo) * 0.05 + 10;
  return [Math.max(0, lo - pad), hi + pad];
}

function lines(ctx, s, rows, t) {
  PLOTTED.forEach((_, k) => {
    ctx.strokeStyle = COLORS[k];
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    let on = false;
    rows.forEach((r, i) => {
      const v = r[k + 1];
      if (v === null || !Number.isFinite(v)) { on = false; return; }
      const [x, y] = [s.x(t[i]), s.y(v)];
      if (on) ctx.lineTo(x, y); else ctx.moveTo(x, y);
      on = true;
    });
    ctx.stroke();
  });
}

function drawLive() {
  const c = $("live"), ctx = c.getContext("2d");
  if (!trail.length) return;
  const t1 = trail[trail.length - 1][0];
  const s = axes(ctx, c.width, c.height, [t1 - WINDOW_S, t1], range(trail, 1), "window, rpm");
  lines(ctx, s, trail, trail.map((r) => r[0]));
}

function drawShift(tr) {
  if (!tr) return;
  const c = $("shift"), ctx = c.getContext("2d");
  const rows = tr.t_s.map((_, i) => [tr.t_s[i], tr.w_e_rad_s[i] * RPM, tr.w_p_rad_s[i] * RPM,
    tr.w_s_geared_rad_s[i] * RPM, tr.w_oby_rad_s[i] * RPM]);
  const t = tr.t_s;
  const s = axes(ctx, c.width, c.height, [t[0], t[t.length - 1]], range(rows, 1), `${tr.row.from}\u2192${tr.row.to}, rpm`);
  const bands = ["#fde7c8", "#d8ecf7", "#dff2dc"];
  for (let i = 0; i < t.length - 1; i++) {
    const p = tr.phase[i];
    if (p >= 1 && p <= 3) {
      ctx.fillStyle = bands[p - 1];
      ctx.fillRect(s.x(t[i]), 10, s.x(t[i + 1]) - s.x(t[i]) + 0.5, c.height - 30);
    }
  }
  lines(ctx, s, rows, t);
  c.dataset.shift = `${tr.row.from}->${tr.row.to}`;
}

async function post(path, body, type) {
  const r = await fetch(path, {
    method: "POST",
    headers: { "x-tcu-token": $("token").value, "content-type": type || "text/plain" },
    body,
  });
  const reply = await r.text();
  $("reply").textContent = `${r.status}: ${reply.trim()}`;
  $("reply").className = r.ok ? "good" : "bad";
  return r;
}

const inject = (line) => post("/api/inject", line);
const drive = (req) => post("/api/drive", JSON.stringify(req), "application/json");

for (const b of document.querySelectorAll("[data-selector]")) b.onclick = () => drive({ selector: b.dataset.selector });
$("paddle-up").onclick = () => drive({ paddle: "up" });
$("paddle-down").onclick = () => drive({ paddle: "down" });
$("release").onclick = () => post("/api/drive/release", "");
for (const [id, key] of [["pedal", "pedal_pct"], ["brake", "brake_pct"]]) {
  $(id).oninput = () => { $(`${id}-pct`).textContent = $(id).value; };
  $(id).onchange = () => drive({ [key]: Number($(id).value) });
}
$("send-command").onclick = () => inject($("command").value);
$("clear-all").onclick = () => inject("clear");
$("clear-dtc").onclick = () => post("/api/clear-dtc", "");

fetch("/api/registry").then((r) => r.json()).then((list) => {
  signals = list;
  list.forEach((s, i) => index.set(s.name, i));
  const es = new EventSource("/api/stream");
  es.onopen = () => { $("link").textContent = "live"; $("link").className = "good"; };
  es.onerror = () => { $("link").textContent = "reconnecting"; $("link").className = "bad"; };
  es.onmessage = (e) => update(JSON.parse(e.data));
});
