// The MSTT studio page: plain JS, one websocket, canvases drawn from the world's geometry.
// Hooks for automation and the message schema: docs/studio.md. Nothing here names a world.
"use strict";

const $ = (id) => document.getElementById(id);
const S = {
  ws: null, style: null, limits: null, worlds: [], world: null, target: null, geometry: null,
  planners: [], demos: [], demo: null, demoPoints: null, admitted: null, frameShape: null,
  stroke: null, drawing: false, goal: null, takesGoal: {}, infoFor: {},
  lanes: [newLane(), newLane()], running: false, compare: false, dirty: false, reconnect: 0,
};

function newLane() {
  return { trail: [], option: null, candidates: null, decisions: 0, last: null, canvases: [], frame: null };
}

// ------------------------------------------------------------------ status and errors
function setStatus(text, state) {
  const st = $("status");
  st.textContent = text;
  if (state) st.dataset.state = state;
}
function showError(message) {
  setStatus("error: " + message, "error");
}

// ------------------------------------------------------------------ the socket
function connect() {
  const token = new URLSearchParams(location.search).get("token");
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" +
    (token ? "?token=" + encodeURIComponent(token) : "");
  const ws = new WebSocket(url);
  S.ws = ws;
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { showError("the studio sent something that is not JSON"); return; }
    try { onMessage(msg); } catch (e) { showError("the page failed on a '" + msg.type + "' message: " + e.message); }
  };
  ws.onclose = (ev) => {
    if (S.ws !== ws) return;
    const why = ev.code === 1009 ? "the message was too big for the studio" :
      ev.code === 4403 ? "the studio refused this page (token or origin)" : "the connection to the studio closed";
    showError(why + (ev.code === 4403 ? "" : "; reconnecting"));
    S.running = false;
    updateButtons();
    if (ev.code !== 4403) setTimeout(connect, Math.min(5000, 300 * (++S.reconnect)));
  };
  ws.onopen = () => { S.reconnect = 0; };
}

function send(msg) {
  if (!S.ws || S.ws.readyState !== WebSocket.OPEN) { showError("not connected to the studio"); return false; }
  S.ws.send(JSON.stringify(msg));
  return true;
}

// ------------------------------------------------------------------ messages from the studio
function onMessage(msg) {
  switch (msg.type) {
    case "hello": return onHello(msg);
    case "world": return onWorld(msg);
    case "demo": return onDemo(msg);
    case "mask": return onMask(msg);
    case "start": return onStart(msg);
    case "decision": return onDecision(msg);
    case "end": return onEnd(msg);
    case "stopped": return onStopped(msg);
    case "replays": return onReplays(msg);
    case "error": return onError(msg);
    case "planner": return onPlanner(msg);
    case "pong": return;
    default: showError("unknown message from the studio: " + msg.type);
  }
}

function fillSelect(sel, items, value) {
  sel.textContent = "";
  for (const it of items) {
    const o = document.createElement("option");
    o.value = it.value; o.textContent = it.label;
    sel.appendChild(o);
  }
  if (value !== undefined && value !== null) sel.value = value;
}

function onHello(msg) {
  S.style = msg.style; S.limits = msg.limits; S.worlds = msg.worlds;
  fillSelect($("world"), msg.worlds.map((w) => ({ value: w.name, label: w.name })), S.world || msg.world);
  document.querySelector(".replay-row").classList.toggle("hidden", !msg.replays);
  drawLegend();
  selectWorld($("world").value, S.world === $("world").value ? S.target : null);
  if (msg.replays) send({ type: "replays" });
}

function selectWorld(world, target) {
  setStatus("loading " + world, "busy");
  send({ type: "select", world: world, target: target || null });
}

function onWorld(msg) {
  const changed = msg.world !== S.world;
  S.world = msg.world; S.target = msg.target; S.geometry = msg.geometry; S.frameShape = msg.frame_shape;
  S.planners = msg.planners; S.demos = msg.demos;
  $("world").value = msg.world;
  fillSelect($("target"), msg.targets.map((t) => ({ value: t, label: t })), msg.target);
  const prev = $("planner").value, prevB = $("compare").value;
  fillSelect($("planner"), msg.planners.map((p) => ({ value: p.key, label: p.label })));
  if (!changed && msg.planners.some((p) => p.key === prev)) $("planner").value = prev;
  fillSelect($("compare"), [{ value: "", label: "none" }].concat(msg.planners.map((p) => ({ value: p.key, label: p.label }))));
  if (!changed && msg.planners.some((p) => p.key === prevB)) $("compare").value = prevB;
  fillSelect($("demo"), msg.demos.map((d) => ({ value: d.name, label: d.label })));
  if (changed) { S.goal = null; }
  S.admitted = null; $("mask-info").textContent = "";
  resetLanes();
  buildViews();
  updateGoalInfo();
  setStatus(msg.planners.length ? "ready: draw a demo, or pick one" : "no planner for " + msg.world, "idle");
  askPlanner();
}

function askPlanner() {
  const key = $("planner").value;
  if (key) send({ type: "info", planner: key });
}

function onPlanner(msg) {
  S.takesGoal[msg.planner] = msg.takes_goal;
  S.infoFor[msg.planner] = msg;
  updateGoalInfo();
  if ($("status").dataset.state !== "error" && !S.running) {
    setStatus("ready (" + (msg.method || msg.planner) + "): draw a demo, or pick one", "idle");
  }
}

function onDemo(msg) {
  S.demo = msg.n_points ? msg : null;
  S.demoPoints = msg.points;
  S.admitted = null; $("mask-info").textContent = "";
  $("demo-info").textContent = msg.n_points ? ("demo: " + msg.n_points + " points, " + msg.source) : "no demo yet";
  const box = $("demo-frames");
  box.textContent = "";
  for (const src of msg.frames || []) {
    const img = document.createElement("img");
    img.src = src; img.width = 48; img.height = 48; img.alt = "demo frame";
    box.appendChild(img);
  }
  if (msg.n_points) setStatus("demo ready (" + msg.n_points + " points): press run, or mask", "idle");
  redraw();
}

function onMask(msg) {
  S.admitted = msg.paths;
  $("mask-info").textContent = msg.needs_mask ?
    ("mask: " + msg.n_feasible + " of " + msg.codebook_size + " tokens feasible" +
     (msg.paths ? " (their paths drawn faintly)" : "")) : "this planner uses no mask";
  $("mask-info").dataset.paths = String(msg.paths ? msg.paths.length : 0);
  setStatus("mask: " + msg.n_feasible + " feasible tokens", "idle");
  redraw();
}

function onStart(msg) {
  const L = S.lanes[msg.lane];
  L.trail = []; L.option = null; L.candidates = null; L.decisions = 0; L.last = null; L.frame = null;
  $("lane-title-" + msg.lane).textContent = msg.label + (msg.method ? " (" + msg.method + ")" : "") +
    (msg.seed !== null && msg.seed !== undefined ? ", seed " + msg.seed : "");
  if (msg.n_feasible !== undefined) {
    $("mask-info").textContent = "mask: " + msg.n_feasible + " of " + msg.codebook_size + " tokens feasible";
  }
  setStatus((msg.replay ? "replaying" : "running") + " (" + msg.label + ")", "running");
  S.running = true; updateButtons();
  redraw();
}

function onDecision(msg) {
  const L = S.lanes[msg.lane];
  L.decisions += 1;
  L.last = msg;
  if (msg.trail) {
    const pts = L.trail.length ? msg.trail.slice(1) : msg.trail;
    for (const p of pts) L.trail.push(p);
  }
  L.option = msg.option; L.candidates = msg.candidates;
  if (msg.frame) L.frame = msg.frame;
  const now = performance.now();
  if (L.decisions === 1) {
    L.tFirst = now;
    if (msg.lane === 0 && S.tRun) $("status").dataset.firstDecisionMs = (now - S.tRun).toFixed(0);
  }
  L.tLast = now;
  if (msg.lane === 0) $("status").dataset.decisions = String(L.decisions);
  else $("status").dataset.decisionsB = String(L.decisions);
  readout(msg.lane);
  if (msg.goal_reached && !L.goalSaid) { L.goalSaid = true; }
  redraw();
}

function onEnd(msg) {
  const L = S.lanes[msg.lane];
  L.ended = msg;
  readout(msg.lane);
  const lanes = S.compare ? [0, 1] : [0];
  if (lanes.every((i) => S.lanes[i].ended || S.lanes[i].failed)) {
    S.running = false; updateButtons();
    const parts = lanes.map((i) => {
      const e = S.lanes[i].ended;
      if (!e) return "lane " + i + " failed";
      if (e.replay) return "replay done: " + e.steps + " steps, return " + e.return;
      return (e.goal ? "goal reached" : "goal not reached") + " at step " + e.steps + ", return " + e.return +
        ", " + e.decisions + " decisions";
    });
    const st = $("status"), L0 = S.lanes[0];
    st.dataset.decisionsEnd = String(L0.ended ? L0.ended.decisions : msg.decisions);
    if (L0.decisions > 1) st.dataset.decisionsPerS = ((L0.decisions - 1) * 1000 / (L0.tLast - L0.tFirst)).toFixed(1);
    setStatus(parts.join(" | "), lanes.some((i) => S.lanes[i].ended && S.lanes[i].ended.goal) ? "goal" : "done");
  }
}

function onStopped(msg) {
  S.lanes[msg.lane].failed = true;
  S.running = false; updateButtons();
  setStatus("stopped", "idle");
}

function onReplays(msg) {
  fillSelect($("replay-list"), msg.runs.map((r) => ({ value: String(r.id), label: r.run + " / " + r.episode + " (" + r.n_steps + " steps)" })));
}

function onError(msg) {
  if (msg.lane !== undefined && msg.lane !== null) {
    S.lanes[msg.lane].failed = true;
    S.running = false; updateButtons();
  }
  showError(msg.message);
}

// ------------------------------------------------------------------ readout
function fmt(v, d) { return v === null || v === undefined ? "–" : (typeof v === "number" ? v.toFixed(d) : String(v)); }
function readout(lane) {
  const L = S.lanes[lane], m = L.last || {}, e = L.ended;
  $("ro-step-" + lane).textContent = fmt(m.step, 0);
  $("ro-dec-" + lane).textContent = String(L.decisions) + (e ? " of " + e.decisions : "");
  $("ro-ret-" + lane).textContent = fmt(m.return, 2);
  $("ro-q-" + lane).textContent = fmt(m.q, 3);
  $("ro-nf-" + lane).textContent = fmt(m.n_feasible, 0);
  // a loop break: the runner drew this option's first action (its frame repeated an earlier one)
  $("ro-fb-" + lane).textContent = (m.fallback || "none") + (m.loop_break ? " · loop break" : "");
  $("ro-cost-" + lane).textContent = fmt(m.cost, 1) + (m.failed ? " / failed" : "");
  $("ro-ms-" + lane).textContent = fmt(m.plan_ms, 1);
  $("ro-goal-" + lane).textContent = m.goal_reached ? "goal reached at step " + m.goal_step : "not yet";
}

function resetLanes() {
  for (let i = 0; i < 2; i++) {
    const L = S.lanes[i];
    L.trail = []; L.option = null; L.candidates = null; L.decisions = 0; L.last = null; L.ended = null;
    L.failed = false; L.frame = null; L.goalSaid = false;
    readout(i);
  }
  $("status").dataset.decisions = "0";
}

// ------------------------------------------------------------------ canvases from the geometry
const WIDTH = { 1: 520, 2: 380 };
function buildViews() {
  const g = S.geometry;
  for (let lane = 0; lane < 2; lane++) {
    const box = $("views-" + lane);
    box.textContent = "";
    const L = S.lanes[lane];
    L.canvases = [];
    const width = WIDTH[Math.min(2, g.views.length)] || 380;
    g.views.forEach((view, vi) => {
      const [x0, y0, x1, y1] = view.bounds;
      const c = document.createElement("canvas");
      c.width = width; c.height = Math.round(width * (y1 - y0) / (x1 - x0));
      c.id = (lane === 0 ? "map" : "map-b") + (vi === 0 ? "" : "-" + view.name);
      c.dataset.worldBounds = [x0, y0, x1, y1].join(",");
      c.dataset.axes = view.axes.join(",");
      c.dataset.view = view.name;
      c.title = view.title;
      const fig = document.createElement("figure");
      const cap = document.createElement("figcaption");
      cap.textContent = view.title;
      fig.appendChild(c); fig.appendChild(cap);
      box.appendChild(fig);
      L.canvases.push({ canvas: c, view: view });
      if (lane === 0) attachDrawing(c, view);
    });
    if (S.frameShape) {
      const fig = document.createElement("figure");
      const img = document.createElement("img");
      img.id = lane === 0 ? "frame" : "frame-b";
      img.width = 192; img.height = 192; img.alt = "first-person view";
      const cap = document.createElement("figcaption");
      cap.textContent = "first-person view";
      fig.appendChild(img); fig.appendChild(cap);
      box.appendChild(fig);
    }
  }
  redraw();
}

function toWorld(canvas, view, ev) {
  const r = canvas.getBoundingClientRect();
  const [x0, y0, x1, y1] = view.bounds;
  const u = (ev.clientX - r.left) / r.width, v = (ev.clientY - r.top) / r.height;
  return [x0 + u * (x1 - x0), y1 - v * (y1 - y0)];
}

function attachDrawing(canvas, view) {
  canvas.addEventListener("mousedown", (ev) => {
    if (ev.button !== 0) return;
    const p = toWorld(canvas, view, ev);
    const tool = $("tool").value;
    if (tool === "goal") return setGoal(p, view);
    if (tool === "drag") { S.stroke = { view: view, pts: [p] }; S.drawing = true; }
    else {
      if (!S.stroke || S.stroke.view !== view) S.stroke = { view: view, pts: [] };
      S.stroke.pts.push(p);
    }
    redraw();
  });
  canvas.addEventListener("mousemove", (ev) => {
    if (!S.drawing || !S.stroke || S.stroke.view !== view) return;
    const p = toWorld(canvas, view, ev), q = S.stroke.pts[S.stroke.pts.length - 1];
    const [x0, y0, x1, y1] = view.bounds, min = 0.004 * Math.max(x1 - x0, y1 - y0);
    if (Math.hypot(p[0] - q[0], p[1] - q[1]) >= min) { S.stroke.pts.push(p); redraw(); }
  });
  const up = () => { if (S.drawing) { S.drawing = false; finishStroke(); } };
  canvas.addEventListener("mouseup", up);
  canvas.addEventListener("mouseleave", up);
  canvas.addEventListener("dblclick", () => { if ($("tool").value === "click") finishStroke(); });
}

// A stroke sets its view's two coordinates; the others come from the current demo at the same
// fraction of the way (or from the world's start when there is no demo yet).
function strokeToDemo(stroke) {
  const g = S.geometry, dims = g.dims.length, [a, b] = stroke.view.axes;
  const base = S.demoPoints && S.demoPoints.length >= 2 ? S.demoPoints : null;
  return stroke.pts.map((p, i) => {
    const f = stroke.pts.length > 1 ? i / (stroke.pts.length - 1) : 0;
    let q;
    if (base) { const j = Math.round(f * (base.length - 1)); q = base[j].slice(); }
    else q = g.start.slice(0, dims);
    q[a] = p[0]; q[b] = p[1];
    return q;
  });
}

function finishStroke() {
  const stroke = S.stroke;
  S.stroke = null;
  if (!stroke) return;
  const pts = strokeToDemo(stroke);
  if (pts.length < 2) { showError("a demo needs at least 2 points: draw a path, not a dot"); redraw(); return; }
  setStatus("sending the demo", "busy");
  send({ type: "set_demo", points: pts.map((q) => q.map((v) => Math.round(v * 1e4) / 1e4)) });
}

function setGoal(p, view) {
  const info = S.takesGoal[$("planner").value];
  if (!info) { showError("this planner plans for the world's fixed goal: a click cannot move it"); return; }
  const g = S.geometry, q = (S.goal || g.goal).slice();
  q[view.axes[0]] = p[0]; q[view.axes[1]] = p[1];
  S.goal = q; updateGoalInfo(); redraw();
}

function updateGoalInfo() {
  const takes = !!S.takesGoal[$("planner").value];
  $("goal-info").textContent = takes ? ("goal: " + (S.goal || S.geometry.goal).map((v) => v.toFixed(2)).join(", ") +
    " (click the map with the goal tool)") : "goal fixed: this planner plans for the world's goal";
  $("goal-info").dataset.takesGoal = takes ? "true" : "false";
  const opt = $("tool").querySelector('option[value="goal"]');
  opt.disabled = !takes;
  if (!takes && $("tool").value === "goal") $("tool").value = "drag";
}

// ------------------------------------------------------------------ drawing
function redraw() {
  if (S.dirty) return;
  S.dirty = true;
  requestAnimationFrame(() => { S.dirty = false; paint(); });
}

function rgba(hex, a) {
  const h = hex.replace("#", "");
  return "rgba(" + parseInt(h.slice(0, 2), 16) + "," + parseInt(h.slice(2, 4), 16) + "," + parseInt(h.slice(4, 6), 16) + "," + a + ")";
}

function paint() {
  if (!S.geometry || !S.style) return;
  const lanes = S.compare ? [0, 1] : [0];
  for (const lane of lanes) {
    const L = S.lanes[lane];
    for (const { canvas, view } of L.canvases) paintView(canvas, view, L, lane);
    const img = $(lane === 0 ? "frame" : "frame-b");
    if (img && L.frame) img.src = L.frame;
  }
}

function paintView(canvas, view, L, lane) {
  const g = S.geometry, st = S.style, ctx = canvas.getContext("2d");
  const [x0, y0, x1, y1] = view.bounds, [a, b] = view.axes;
  const sx = canvas.width / (x1 - x0), sy = canvas.height / (y1 - y0);
  const X = (p) => (p[a] - x0) * sx, Y = (p) => (y1 - p[b]) * sy;
  ctx.fillStyle = st.background; ctx.fillRect(0, 0, canvas.width, canvas.height);
  for (const s of g.shapes) {
    if (s.kind !== "box") continue;
    const r = st.roles[s.role] || { fill: "#999999" };
    const u0 = Math.round(X(s.low)), u1 = Math.round(X(s.high)), v0 = Math.round(Y(s.high)), v1 = Math.round(Y(s.low));
    if (r.fill) { ctx.fillStyle = rgba(r.fill, r.alpha === undefined ? 1 : r.alpha); ctx.fillRect(u0, v0, u1 - u0, v1 - v0); }
    if (r.stroke) {
      ctx.setLineDash(r.dash ? [5, 4] : []); ctx.strokeStyle = r.stroke; ctx.lineWidth = 1;
      ctx.strokeRect(u0 + 0.5, v0 + 0.5, u1 - u0 - 1, v1 - v0 - 1); ctx.setLineDash([]);
    }
    if (s.label && s.role === "room") {
      ctx.fillStyle = "#6b6254"; ctx.font = "12px sans-serif"; ctx.fillText(s.label, u0 + 4, v0 + 14);
    }
  }
  const line = (pts, color, width, dash) => {
    if (!pts || pts.length < 2) return;
    ctx.beginPath(); ctx.setLineDash(dash || []); ctx.strokeStyle = color; ctx.lineWidth = width;
    ctx.moveTo(X(pts[0]), Y(pts[0]));
    for (let i = 1; i < pts.length; i++) ctx.lineTo(X(pts[i]), Y(pts[i]));
    ctx.stroke(); ctx.setLineDash([]);
  };
  const dot = (p, color, r) => { ctx.beginPath(); ctx.fillStyle = color; ctx.arc(X(p), Y(p), r, 0, 2 * Math.PI); ctx.fill(); };
  // goal and start
  const goal = S.goal || g.goal;
  ctx.beginPath(); ctx.setLineDash([4, 3]); ctx.strokeStyle = st.goal; ctx.lineWidth = 2;
  ctx.ellipse(X(goal), Y(goal), g.goal_radius * sx, g.goal_radius * sy, 0, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
  dot(goal, st.goal, 4); dot(g.start, st.start, 5);
  // what the demo admits, faintly
  for (const p of S.admitted || []) line(p, rgba(st.admitted, 0.2), 1);
  // the candidates of the last decision
  const c = L.candidates;
  if (c) c.paths.forEach((p, i) => line(p, rgba(c.feasible[i] ? st.feasible : st.rejected, 0.35), 1));
  // the demo, and the stroke being drawn
  if (S.demoPoints) line(S.demoPoints, rgba(st.demo, 0.8), 2, [6, 4]);
  if (S.stroke && lane === 0) {
    const pts = strokeToDemo(S.stroke);
    if (S.stroke.view === view) line(pts, st.demo, 2);
    for (const p of pts) if (S.stroke.view === view) dot(p, st.demo, 2);
  }
  // the trail and the executed option
  line(L.trail, st.trail, 2);
  line(L.option, st.option, 3);
  if (L.trail.length) dot(L.trail[L.trail.length - 1], st.trail, 5);
}

function drawLegend() {
  const st = S.style, items = [["demo", st.demo], ["trail", st.trail], ["executed option", st.option],
    ["feasible candidate", st.feasible], ["rejected by the mask", st.rejected], ["admitted by the demo", st.admitted],
    ["start", st.start], ["goal", st.goal]];
  const box = $("legend");
  box.textContent = "";
  for (const [label, color] of items) {
    const s = document.createElement("span");
    const sw = document.createElement("i");
    sw.style.background = color;
    s.appendChild(sw); s.appendChild(document.createTextNode(label));
    box.appendChild(s);
  }
}

// ------------------------------------------------------------------ buttons
function updateButtons() {
  $("run").disabled = S.running;
  $("pause").textContent = S.paused ? "resume" : "pause";
}

function runNow() {
  const planner = $("planner").value;
  if (!planner) { showError("no planner for this world"); return; }
  const compare = $("compare").value || null;
  S.compare = !!compare;
  $("lane-1").classList.toggle("hidden", !S.compare);
  for (const el of document.querySelectorAll(".b")) el.classList.toggle("hidden", !S.compare);
  resetLanes();
  S.tRun = performance.now();
  const st = $("status");
  delete st.dataset.firstDecisionMs; delete st.dataset.decisionsPerS; delete st.dataset.decisionsEnd;
  const seed = parseInt($("seed").value || "0", 10);
  const msg = { type: "run", planner: planner, compare: compare, seed: isNaN(seed) ? 0 : seed,
    speed: parseFloat($("speed").value) };
  if (S.goal && S.takesGoal[planner]) msg.goal = S.goal;
  S.paused = false; updateButtons();
  setStatus("starting", "busy");
  if (send(msg)) { S.running = true; updateButtons(); }
}

function readFile(file) {
  const lim = S.limits || { max_upload_bytes: 8 << 20 };
  if (file.size > lim.max_upload_bytes) {
    showError(file.name + " is " + (file.size / 1048576).toFixed(1) + " MB; the limit is " +
      (lim.max_upload_bytes / 1048576).toFixed(0) + " MiB");
    return;
  }
  const reader = new FileReader();
  reader.onload = () => {
    const bytes = new Uint8Array(reader.result);
    let bin = "";
    for (let i = 0; i < bytes.length; i += 0x8000) bin += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
    setStatus("sending " + file.name, "busy");
    send({ type: "upload", name: file.name, data: btoa(bin) });
  };
  reader.onerror = () => showError("cannot read " + file.name);
  reader.readAsArrayBuffer(file);
}

function init() {
  $("world").addEventListener("change", () => selectWorld($("world").value, null));
  $("target").addEventListener("change", () => selectWorld(S.world, $("target").value));
  $("planner").addEventListener("change", () => { updateGoalInfo(); askPlanner(); });
  $("run").addEventListener("click", runNow);
  $("pause").addEventListener("click", () => {
    S.paused = !S.paused; updateButtons();
    send({ type: "control", action: S.paused ? "pause" : "resume" });
  });
  $("step").addEventListener("click", () => { S.paused = true; updateButtons(); send({ type: "control", action: "step" }); });
  $("stop").addEventListener("click", () => {
    S.paused = false; updateButtons(); send({ type: "control", action: "stop" });
    resetLanes(); redraw(); setStatus("reset", "idle");
  });
  $("speed").addEventListener("change", () => send({ type: "control", action: "speed", speed: parseFloat($("speed").value) }));
  $("clear").addEventListener("click", () => { S.stroke = null; S.goal = null; resetLanes(); send({ type: "clear" }); updateGoalInfo(); });
  $("mask").addEventListener("click", () => { setStatus("asking the planner for the mask", "busy"); send({ type: "mask", planner: $("planner").value }); });
  $("pick").addEventListener("click", () => { setStatus("loading the demo", "busy"); send({ type: "pick_demo", name: $("demo").value }); });
  $("finish").addEventListener("click", finishStroke);
  $("demo-file").addEventListener("change", (ev) => { const f = ev.target.files[0]; if (f) readFile(f); ev.target.value = ""; });
  $("replay").addEventListener("click", () => {
    S.compare = false; $("lane-1").classList.add("hidden"); resetLanes();
    send({ type: "replay", id: parseInt($("replay-list").value, 10) });
  });
  $("replays").addEventListener("click", () => send({ type: "replays" }));
  document.addEventListener("keydown", (ev) => { if (ev.key === "Enter" && S.stroke) finishStroke(); });
  connect();
}

document.addEventListener("DOMContentLoaded", init);
