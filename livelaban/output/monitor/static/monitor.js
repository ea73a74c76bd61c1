// The livelaban monitor page: state over a WebSocket (/ws), drawn with uPlot. No build step, nothing fetched
// from elsewhere. The state's layout is in livelaban/output/monitor/state.py and docs/monitor.md.
"use strict";

const FACTORS = ["space", "time", "weight", "flow"];
const COLORS = { final: "#1a7f37", provisional: "#d97706", retracted: "#9ca3af", mark: "#7c3aed" };
const charts = new Map(); // performer id -> {plot, range, state}
let marks = [];

// A histogram array of the state: little-endian float32 in base64; NaN (not judged yet) becomes a gap.
function f32(b64) {
  const bytes = atob(b64), u8 = new Uint8Array(bytes.length);
  for (let i = 0; i < bytes.length; i++) u8[i] = bytes.charCodeAt(i);
  return Array.from(new Float32Array(u8.buffer), (v) => (Number.isNaN(v) ? null : v));
}

// Replace an element's content only when it changed: an unchanged table costs no layout or paint.
const shown = new WeakMap();
function setHTML(el, html) { if (shown.get(el) !== html) { el.innerHTML = html; shown.set(el, html); } }
function esc(text) { return String(text).replace(/[&<>"]/g, (c) => `&#${c.charCodeAt(0)};`); }

function fmt(x, digits) { return x === null || x === undefined ? "–" : x.toFixed(digits); }

function statusLine(s) {
  const st = s.status;
  const el = document.getElementById("status");
  el.classList.toggle("paused", !!s.paused);
  const mon = s.monitor || {}, feed = s.feed || {};
  const tail = ` · monitor: updates ${mon.updates || 0}, dropped ${(mon.client_dropped || 0) + (feed.dropped || 0)}`;
  if (!st) { el.textContent = "waiting for the first status" + (s.paused ? " · PAUSED" : "") + tail; return; }
  el.textContent = `fps ${fmt(st.fps, 1)} · frames ${st.frames} · dropped ${st.dropped} · malformed ${st.malformed}` +
    ` · skipped ${st.skipped} · reconnects ${st.reconnects} · latency p99 ${fmt(st.latency_ms, 2)} ms` +
    ` · performers ${st.performers}` + (s.paused ? ` · PAUSED (${s.paused_frames} frames dropped)` : "") + tail;
}

function drawMarkers(u, entry) {
  const ctx = u.ctx, { left, top, width, height } = u.bbox;
  const line = (t, color, dash, label) => {
    const x = u.valToPos(t, "x", true);
    if (!(x >= left && x <= left + width)) return;
    ctx.save();
    ctx.strokeStyle = color; ctx.lineWidth = 2 * devicePixelRatio; ctx.setLineDash(dash);
    ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
    if (label) { ctx.fillStyle = color; ctx.font = `${11 * devicePixelRatio}px sans-serif`; ctx.fillText(label, x + 3, top + 12 * devicePixelRatio); }
    ctx.restore();
  };
  const st = entry.state;
  for (const o of st.other || []) { // phrases and later spans, shaded
    if (o.t_start_s === undefined || o.t_end_s === undefined) continue;
    const x0 = u.valToPos(o.t_start_s, "x", true), x1 = u.valToPos(o.t_end_s, "x", true);
    ctx.save(); ctx.fillStyle = "rgba(124,58,237,0.08)"; ctx.fillRect(x0, top, x1 - x0, height); ctx.restore();
  }
  const latest = new Map(); // a provisional boundary shows as retracted once retracted
  for (const b of st.boundaries) {
    if (b.status === "final") line(b.t_s, COLORS.final, [], "");
    else latest.set(b.frame, b);
  }
  for (const b of latest.values()) line(b.t_s, COLORS[b.status], b.status === "retracted" ? [2, 4] : [6, 4], "");
  for (const m of marks) if (m.t_s !== null) line(m.t_s, COLORS.mark, [1, 3], m.name);
}

function section(id) {
  let entry = charts.get(id);
  if (entry) return entry;
  const el = document.createElement("section");
  el.className = "performer"; el.dataset.performer = id;
  el.innerHTML = `<h2>performer ${esc(id)} <small class="now"></small></h2><div class="chart"></div>
    <div class="row"><div><h3>Last segments: Effort</h3><div class="segments"></div></div>
    <div><h3>Boundaries</h3><table class="boundaries"><thead><tr><th>status</th><th>frame</th><th>t (s)</th>
    <th>strength</th><th>lag (s)</th></tr></thead><tbody></tbody></table></div></div>`;
  document.getElementById("performers").appendChild(el);
  entry = { el, range: [0, 20], state: null };
  const opts = {
    width: Math.max(400, el.clientWidth - 30), height: 220,
    scales: { x: { time: false, range: () => entry.range } },
    series: [{ label: "t (s)" },
      { label: "votes", stroke: "#333", width: 1 },
      { label: "upper threshold", stroke: "#dc2626", width: 1, dash: [4, 4] },
      { label: "lower threshold", stroke: "#2563eb", width: 1, dash: [4, 4] }],
    axes: [{ label: "source time (s)" }, { label: "votes" }],
    hooks: { draw: [(u) => drawMarkers(u, entry)] },
  };
  entry.plot = new uPlot(opts, [[], [], [], []], el.querySelector(".chart"));
  charts.set(id, entry);
  return entry;
}

function effortBars(seg) {
  const rows = FACTORS.map((f) => {
    const v = seg.effort[f];
    const w = v === null ? 0 : Math.min(1, Math.abs(v)) * 50;
    const pos = v !== null && v < 0 ? `right:50%` : `left:50%`;
    return `<div class="factor"><span class="name">${f}</span><span class="bar"><span class="fill${v !== null && v < 0 ? " neg" : ""}"` +
      ` style="${pos};width:${w}%"></span></span><span class="value">${v === null ? "–" : v.toFixed(2)}</span></div>`;
  });
  return `<div class="segment"><div>${seg.t_start_s.toFixed(1)}–${seg.t_end_s.toFixed(1)} s</div>${rows.join("")}</div>`;
}

function showPerformer(p, windowS) {
  const entry = section(p.id);
  entry.state = p;
  const now = p.now_s === null ? 0 : p.now_s;
  entry.range = [now - windowS, now];
  entry.el.querySelector(".now").textContent = p.now_s === null ? "" : `now ${now.toFixed(1)} s`;
  const h = p.hist;
  if (h) entry.plot.setData([Array.from({ length: h.n }, (_, k) => h.t0_s + k * h.dt_s), f32(h.votes), f32(h.upper), f32(h.lower)]);
  setHTML(entry.el.querySelector(".segments"), p.segments.slice(-6).reverse().map(effortBars).join(""));
  setHTML(entry.el.querySelector("table.boundaries tbody"), p.boundaries.slice(-12).reverse().map((b) =>
    `<tr class="boundary ${b.status}"><td>${b.status}</td><td>${b.frame}</td><td>${b.t_s.toFixed(2)}</td>` +
    `<td>${b.strength.toFixed(1)}</td><td>${((b.decided_at - b.frame) / (p.rate_hz || 30)).toFixed(2)}</td></tr>`).join(""));
}

function show(s) {
  window.lastState = s;
  marks = s.marks || [];
  statusLine(s);
  for (const p of s.performers) showPerformer(p, s.window_s);
  setHTML(document.getElementById("marks"), marks.slice(-10).reverse().map((m) =>
    `<li class="mark">${esc(m.name)} at ${m.t_s === null ? "–" : m.t_s.toFixed(2) + " s"}</li>`).join(""));
}

function connect(delayMs) {
  const conn = document.getElementById("conn");
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onopen = () => { conn.textContent = "live"; conn.className = "up"; delayMs = 500; };
  ws.onmessage = (msg) => show(JSON.parse(msg.data));
  ws.onclose = () => {
    conn.textContent = "disconnected"; conn.className = "down";
    setTimeout(() => connect(Math.min(5000, delayMs * 2)), delayMs);
  };
}

window.addEventListener("resize", () => {
  for (const e of charts.values()) e.plot.setSize({ width: Math.max(400, e.el.clientWidth - 30), height: 220 });
});
connect(500);
