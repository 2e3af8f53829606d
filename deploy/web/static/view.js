// swarmpath view: draws what the server pushes (deploy/web/scene.py) on one canvas, no framework.
// Messages: hello {mode}, world {bounds, obstacles, doors, robots [[id, x, y]], start, goal},
// update {full, rows [[id, cls, cost, next_hop, theta_d, gamma, neighbours]], dead, status}.
"use strict";

const params = new URLSearchParams(location.search);
// The token comes once in the URL the view printed; kept for this tab only, and out of the address bar
// (history, screenshots, a shared link) from then on.
const token = params.get("token") || sessionStorage.getItem("swarmpath-token") || "";
if (params.has("token")) {
  sessionStorage.setItem("swarmpath-token", token);
  params.delete("token");
  const rest = params.toString();
  history.replaceState(null, "", location.pathname + (rest ? `?${rest}` : "") + location.hash);
}
const clientName = Math.random().toString(36).slice(2);
const CLASS_COLOUR = ["#2ca02c", "#9a9a9a", "#ffffff"];
const $ = (id) => document.getElementById(id);

const state = {
  mode: null, world: null, pos: new Map(), rows: new Map(), dead: new Set(), status: null,
  selected: null, hover: null, addMode: false, grid: null, at: -1, rounds: [], playing: null, seeking: false,
  draws: 0, drawMs: 0, pathDrawn: false, updates: 0,
};
window.swarmview = state; // read by the browser tests

// --- the connection ------------------------------------------------------------------------------------
let ws = null;
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(`${proto}://${location.host}/ws?token=${encodeURIComponent(token)}&client=${clientName}`);
  ws.onopen = () => { $("conn").textContent = "connected"; };
  ws.onclose = () => {
    $("conn").textContent = "disconnected";
    if (state.mode !== "replay") setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => take(JSON.parse(ev.data));
}

function take(m) {
  if (m.type === "hello") {
    state.mode = m.mode;
    $("controls").classList.toggle("hidden", m.mode !== "live");
    $("replay").classList.toggle("hidden", m.mode !== "replay");
    if (m.mode === "replay") {
      state.rounds = m.rounds;
      $("slider").max = Math.max(0, m.rounds.length - 1);
    }
  } else if (m.type === "world") {
    state.world = m;
    state.pos = new Map(m.robots.map((r) => [r[0], [r[1], r[2]]]));
    $("title").textContent = m.name;
    buildGrid();
    doorButtons();
  } else if (m.type === "update") {
    state.updates++;
    if (m.full) state.rows = new Map();
    for (const r of m.rows) state.rows.set(r[0], r);
    if (m.dead) state.dead = new Set(m.dead);
    const samePath = state.status && state.status.path.join() === m.status.path.join();
    state.status = m.status;
    if (m.at !== undefined) {
      state.at = m.at;
      state.seeking = false;
      $("slider").value = m.at;
      $("pos").textContent = `record ${m.at + 1}/${state.rounds.length}, round ${state.rounds[m.at]}`;
    }
    showStatus();
    if (state.selected !== null) showRobot(state.selected, false);
    // the figures alone moved (the round): the canvas stays as it is
    if (!m.full && !m.rows.length && !m.dead && samePath) return;
  }
  redraw();
}

// --- drawing ----------------------------------------------------------------------------------------------
const canvas = $("canvas");
const ctx = canvas.getContext("2d");
let view = { s: 1, ox: 0, oy: 0 }; // pixel = (world - origin) * s, y flipped
let pending = false;
function redraw() {
  if (!pending) { pending = true; requestAnimationFrame(draw); }
}
window.addEventListener("resize", redraw);

function fit() {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
  }
  const [xmin, ymin, xmax, ymax] = state.world.bounds;
  const pad = 16;
  const s = Math.min((w - 2 * pad) / (xmax - xmin), (h - 2 * pad) / (ymax - ymin));
  view = { s, ox: (w - s * (xmax - xmin)) / 2 - s * xmin, oy: (h + s * (ymax - ymin)) / 2 + s * ymin, dpr };
}
const px = (x) => view.ox + view.s * x;
const py = (y) => view.oy - view.s * y;
const wx = (X) => (X - view.ox) / view.s;
const wy = (Y) => (view.oy - Y) / view.s;

function poly(points) {
  ctx.beginPath();
  points.forEach(([x, y], i) => (i ? ctx.lineTo(px(x), py(y)) : ctx.moveTo(px(x), py(y))));
  ctx.closePath();
}

function draw() {
  pending = false;
  if (!state.world) return;
  const t0 = performance.now();
  fit();
  ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
  ctx.clearRect(0, 0, canvas.clientWidth, canvas.clientHeight);
  const W = state.world;
  const [xmin, ymin, xmax, ymax] = W.bounds;
  ctx.fillStyle = "#fff";
  ctx.fillRect(px(xmin), py(ymax), view.s * (xmax - xmin), view.s * (ymax - ymin));
  ctx.lineWidth = 2; ctx.strokeStyle = "#000";
  ctx.strokeRect(px(xmin), py(ymax), view.s * (xmax - xmin), view.s * (ymax - ymin));
  ctx.fillStyle = "#111";
  for (const o of W.obstacles) { poly(o); ctx.fill(); }
  for (const d of W.doors) {
    poly(d.polygon);
    if (d.closed) { ctx.fillStyle = "#8b4513"; ctx.fill(); }
    else { ctx.setLineDash([4, 3]); ctx.strokeStyle = "#8b4513"; ctx.lineWidth = 1; ctx.stroke(); ctx.setLineDash([]); }
  }
  const n = Math.max(1, state.pos.size);
  const spacing = Math.sqrt(((xmax - xmin) * (ymax - ymin)) / n);
  const r = Math.max(1.2, Math.min(8, 0.2 * spacing * view.s));

  // the tree: every robot's link to its next hop, one path
  ctx.beginPath();
  for (const [id, row] of state.rows) {
    const a = state.pos.get(id), b = row[3] === null ? undefined : state.pos.get(row[3]);
    if (a && b && !state.dead.has(id)) { ctx.moveTo(px(a[0]), py(a[1])); ctx.lineTo(px(b[0]), py(b[1])); }
  }
  ctx.strokeStyle = "#9ec3e6"; ctx.lineWidth = r > 3 ? 1 : 0.6; ctx.stroke();

  // the selected robot's neighbourhood
  const sel = state.selected !== null ? state.rows.get(state.selected) : null;
  if (sel && state.pos.get(sel[0])) {
    const a = state.pos.get(sel[0]);
    ctx.beginPath();
    for (const j of sel[6]) { const b = state.pos.get(j); if (b) { ctx.moveTo(px(a[0]), py(a[1])); ctx.lineTo(px(b[0]), py(b[1])); } }
    ctx.strokeStyle = "#f0a030"; ctx.lineWidth = 1.5; ctx.stroke();
  }

  // the start-to-goal path
  const path = (state.status && state.status.path) || [];
  state.pathDrawn = path.length > 0;
  if (path.length) {
    ctx.beginPath();
    path.forEach((id, i) => { const p = state.pos.get(id); if (p) (i ? ctx.lineTo(px(p[0]), py(p[1])) : ctx.moveTo(px(p[0]), py(p[1]))); });
    ctx.strokeStyle = "#1f5fd6"; ctx.lineWidth = Math.max(2, r * 0.8); ctx.lineJoin = "round"; ctx.stroke();
  }

  // robots by colour, one path per colour
  const groups = [[], [], [], [], []]; // S, SM, U, no report yet, dead
  for (const [id, p] of state.pos) {
    if (state.dead.has(id)) groups[4].push(p);
    else { const row = state.rows.get(id); groups[row ? row[1] : 3].push(p); }
  }
  const fills = [...CLASS_COLOUR, "#e8e8e8", "#e33"];
  for (let g = 0; g < groups.length; g++) {
    if (!groups[g].length) continue;
    ctx.fillStyle = fills[g];
    if (r < 2.5) { // too small to tell a disc from a square, and squares are cheap: tens of thousands
      for (const p of groups[g]) ctx.fillRect(px(p[0]) - r, py(p[1]) - r, 2 * r, 2 * r);
      if (g === 2) { // white on white: an outline says where a U robot is
        ctx.strokeStyle = "#555"; ctx.lineWidth = 0.5;
        for (const p of groups[g]) ctx.strokeRect(px(p[0]) - r, py(p[1]) - r, 2 * r, 2 * r);
      }
      continue;
    }
    ctx.beginPath();
    for (const p of groups[g]) { const X = px(p[0]), Y = py(p[1]); ctx.moveTo(X + r, Y); ctx.arc(X, Y, r, 0, 2 * Math.PI); }
    ctx.fill(); ctx.strokeStyle = "#333"; ctx.lineWidth = 0.6; ctx.stroke();
  }
  // theta_d of SM robots: a short red tick, when there is room to see it
  if (r >= 3) {
    ctx.beginPath();
    for (const [id, row] of state.rows) {
      const p = state.pos.get(id);
      if (!p || row[1] !== 1 || row[4] === null) continue;
      const dx = 1.8 * r * Math.cos(row[4]), dy = 1.8 * r * Math.sin(row[4]);
      ctx.moveTo(px(p[0]) - dx, py(p[1]) + dy); ctx.lineTo(px(p[0]) + dx, py(p[1]) - dy);
    }
    ctx.strokeStyle = "#d22"; ctx.lineWidth = 1; ctx.stroke();
  }
  // the carried object (swarmpath run --carry): its rectangle at its latest pose, a tick at its front
  const obj = state.status && state.status.object;
  if (obj) {
    const [x, y, th] = obj.pose, c = Math.cos(th), s = Math.sin(th), a = obj.length / 2, b = obj.width / 2;
    poly([[-a, -b], [a, -b], [a, b], [-a, b]].map(([u, v]) => [x + u * c - v * s, y + u * s + v * c]));
    ctx.fillStyle = obj.status === "stopped" ? "rgba(200,40,40,0.45)" : "rgba(40,150,60,0.45)"; ctx.fill();
    ctx.strokeStyle = "#145a28"; ctx.lineWidth = 2; ctx.stroke();
    ctx.beginPath(); ctx.moveTo(px(x), py(y)); ctx.lineTo(px(x + a * c), py(y + a * s)); ctx.stroke();
  }
  // start, goal, hover and selection rings
  const ring = (id, colour, k) => {
    const p = state.pos.get(id); if (!p) return;
    ctx.beginPath(); ctx.arc(px(p[0]), py(p[1]), r * k + 2, 0, 2 * Math.PI);
    ctx.strokeStyle = colour; ctx.lineWidth = 2.5; ctx.stroke();
  };
  ring(W.start, "#1f5fd6", 1.6); ring(W.goal, "#c0392b", 1.6);
  if (state.hover !== null) ring(state.hover, "#f0a030", 1.2);
  if (state.selected !== null) ring(state.selected, "#000", 1.4);
  state.draws++;
  state.drawMs = performance.now() - t0; // the browser tests read it: a frame must stay well under 100 ms
}

// --- picking: a grid of robots, rebuilt with the world ----------------------------------------------------
function buildGrid() {
  const [xmin, ymin, xmax, ymax] = state.world.bounds;
  const cell = Math.max(1e-6, Math.sqrt(((xmax - xmin) * (ymax - ymin)) / Math.max(1, state.pos.size)) * 2);
  const grid = new Map();
  for (const [id, p] of state.pos) {
    const k = `${Math.floor(p[0] / cell)},${Math.floor(p[1] / cell)}`;
    if (!grid.has(k)) grid.set(k, []);
    grid.get(k).push(id);
  }
  state.grid = { cell, grid };
}

function pick(X, Y) {
  if (!state.grid) return null;
  const x = wx(X), y = wy(Y), { cell, grid } = state.grid;
  const cx = Math.floor(x / cell), cy = Math.floor(y / cell);
  let best = null, bestD = Infinity;
  for (let i = cx - 1; i <= cx + 1; i++) for (let j = cy - 1; j <= cy + 1; j++) {
    for (const id of grid.get(`${i},${j}`) || []) {
      const p = state.pos.get(id), d = (p[0] - x) ** 2 + (p[1] - y) ** 2;
      if (d < bestD) { bestD = d; best = id; }
    }
  }
  const limit = Math.max(10 / view.s, cell / 2);
  return bestD <= limit * limit ? best : null;
}

canvas.addEventListener("mousemove", (ev) => {
  const rect = canvas.getBoundingClientRect();
  const id = pick(ev.clientX - rect.left, ev.clientY - rect.top);
  const tip = $("tip");
  if (id !== state.hover) { state.hover = id; redraw(); }
  if (id === null) { tip.style.display = "none"; return; }
  const row = state.rows.get(id);
  tip.textContent = `robot ${id}` + (state.dead.has(id) ? " (dead)" : "") +
    (row ? `\n${["S", "SM", "U"][row[1]]}  cost ${fmt(row[2])}  next ${row[3] ?? "-"}` : "\nno report yet");
  tip.style.left = `${ev.clientX - rect.left + 14}px`; tip.style.top = `${ev.clientY - rect.top + 10}px`;
  tip.style.display = "block";
});
canvas.addEventListener("mouseleave", () => { $("tip").style.display = "none"; state.hover = null; redraw(); });
canvas.addEventListener("click", (ev) => {
  const rect = canvas.getBoundingClientRect();
  const X = ev.clientX - rect.left, Y = ev.clientY - rect.top;
  if (state.addMode) {
    state.addMode = false; $("add").classList.remove("on");
    control({ action: "add", x: wx(X), y: wy(Y), heading: 0 });
    return;
  }
  const id = pick(X, Y);
  state.selected = id;
  $("kill").disabled = id === null || state.mode !== "live";
  if (id === null) $("robot").textContent = "hover or click a robot";
  else showRobot(id, true);
  redraw();
});

// --- the side panel ----------------------------------------------------------------------------------
const fmt = (v, d = 3) => (v === null || v === undefined ? "-" : typeof v === "number" ? v.toFixed(d) : String(v));
function table(el, rows) {
  el.innerHTML = "";
  for (const [k, v] of rows) {
    const tr = el.insertRow(); tr.insertCell().textContent = k; tr.insertCell().textContent = v;
  }
}
function showStatus() {
  const s = state.status; if (!s) return;
  table($("status"), [
    ["round", s.round], ["robots alive", `${s.alive} / ${s.robots}`],
    ["settled", `${s.settled} / ${s.alive}` + (s.settled_all ? " (all)" : "")],
    ["path", s.path.length ? `${s.path.length} robots` : s.settled_all ? "no path" : "none yet"],
    ["path cost", fmt(s.path_cost)],
    ["psi", fmt(s.psi)], ["gamma (path mean)", fmt(s.path_gamma)],
    ...(s.object ? [["object", `${s.object.status}${s.object.reason ? ": " + s.object.reason : ""} (round ${s.object.round})`]] : []),
  ]);
  const ev = $("events");
  ev.innerHTML = "";
  for (const e of s.events.slice().reverse()) {
    const d = document.createElement("div"); d.className = e.kind;
    d.textContent = `r${e.round}  ${e.text}`; ev.appendChild(d);
  }
  for (const b of document.querySelectorAll("#doors button")) {
    const closed = s.doors[b.dataset.door];
    b.textContent = `${b.dataset.door}: ${closed ? "closed - open it" : "open - close it"}`;
    b.dataset.closed = closed ? "1" : "0";
  }
}
function doorButtons() {
  const box = $("doors");
  box.innerHTML = "";
  if (!state.world.doors.length) box.textContent = "no doors in this world";
  for (const d of state.world.doors) {
    const b = document.createElement("button");
    b.dataset.door = d.name; b.id = `door-${d.name}`; b.dataset.closed = d.closed ? "1" : "0";
    b.textContent = `${d.name}: ${d.closed ? "closed - open it" : "open - close it"}`;
    b.onclick = () => control({ action: "door", name: d.name, closed: b.dataset.closed !== "1" });
    box.appendChild(b); box.appendChild(document.createElement("br"));
  }
}
async function showRobot(id, fresh) {
  const res = await fetch(`/api/robot/${id}?token=${encodeURIComponent(token)}&client=${clientName}`);
  if (!res.ok || state.selected !== id) return;
  const r = await res.json();
  const rows = [["id", r.id + (r.alive ? "" : " (dead)")], ["class", r.class ?? "-"], ["theta_d [rad]", fmt(r.theta_d)],
    ["gamma", fmt(r.gamma)], ["cost", fmt(r.cost)], ["next hop", r.next_hop ?? "-"],
    ["neighbours", (r.neighbours || []).join(" ") || "-"], ["position [m]", `${fmt(r.x, 2)}, ${fmt(r.y, 2)}`]];
  const el = $("robot");
  el.innerHTML = "<table></table><div style='margin-top:4px;color:#666'>last reports that changed it</div><table></table>";
  const [t1, t2] = el.querySelectorAll("table");
  table(t1, rows);
  table(t2, (r.last || []).map((m) => [`round ${m.round}`, `${m.class} cost ${fmt(m.cost)} next ${m.next_hop ?? "-"}`]));
  if (fresh) redraw();
}

// --- controls (live) and the replay's transport ---------------------------------------------------------
async function control(cmd) {
  $("msg").textContent = "";
  const res = await fetch(`/api/control`, {
    method: "POST", headers: { "Content-Type": "application/json", "X-Swarmpath-Token": token }, body: JSON.stringify(cmd),
  });
  const answer = await res.json().catch(() => ({ ok: false, error: `HTTP ${res.status}` }));
  $("msg").textContent = answer.ok ? answer.text : answer.error;
  $("msg").style.color = answer.ok ? "#2c7a2c" : "#b00";
  state.lastControl = answer;
}
$("kill").onclick = () => state.selected !== null && control({ action: "kill", id: state.selected });
$("add").onclick = () => { state.addMode = !state.addMode; $("add").classList.toggle("on", state.addMode); };
$("setloss").onclick = () => control({ action: "loss", probability: Number($("loss").value) });

// one seek in flight at a time: a busy server (or a page of 10,000 robots) is not sent a queue of them
function seek(k) {
  if (!ws || ws.readyState !== 1 || state.seeking) return;
  state.seeking = true;
  ws.send(JSON.stringify({ seek: k }));
}
function play() {
  if (state.playing) { clearInterval(state.playing); state.playing = null; $("play").textContent = "play"; return; }
  $("play").textContent = "pause";
  state.playing = setInterval(() => {
    if (state.at >= state.rounds.length - 1) { play(); return; }
    seek(state.at + 1);
  }, 100);
}
$("play").onclick = play;
$("step").onclick = () => seek(state.at + 1);
$("slider").oninput = () => { state.seeking = false; seek(Number($("slider").value)); };

connect();
