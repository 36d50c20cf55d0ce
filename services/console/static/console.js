// The telesocial console's page: one WebSocket, plain canvas drawing, no framework.
// The server decides what this page may see and do; hiding a panel here is for the
// eyes only (services/console/views.py and actions.py are the checks that count).
"use strict";

const $ = (id) => document.getElementById(id);
const state = {
  role: "", user: "", panels: [], topics: {}, received: {}, trail: [],
  events: [], nextId: 1, pending: {}, presses: 0,
  // Message -> drawn latency (ms) of perception/tracks: arrival at the console to the
  // frame that drew it; read by bench/console_latency.py.
  latency: [], undrawn: [],
};
window.consoleState = state;

// -- the socket ------------------------------------------------------------------

let ws = null;
function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(`${scheme}://${location.host}/ws`);
  ws.onopen = () => setConn(true);
  ws.onclose = (e) => {
    setConn(false, e.reason);
    // 4401: no live session (logged out, the password changed, the user removed, its
    // role changed, expired): the login page says which; reconnecting would not help.
    if (e.code === 4401) { loggedOut(e.reason); return; }
    setTimeout(connect, 1000);
  };
  ws.onmessage = (e) => onBatch(JSON.parse(e.data));
}
function loggedOut(why) {
  location.href = "/login?ended=" + encodeURIComponent(why || "log in");
}
// A POST of JSON, as the server takes state changes (a form post it refuses).
async function logOut() {
  await fetch("/logout", {method: "POST", body: "{}", headers: {"Content-Type": "application/json"}})
    .catch(() => null);
  loggedOut("logged out");
}
function setConn(ok, why) {
  $("conn").textContent = ok ? "connected" : `disconnected${why ? ": " + why : ""}`;
  $("conn").className = ok ? "good" : "bad";
}
function send(request, onReply) {
  if (!ws || ws.readyState !== WebSocket.OPEN) { toast("not connected"); return; }
  const id = state.nextId++;
  if (onReply) state.pending[id] = onReply;
  ws.send(JSON.stringify({id, ...request}));
}
window.consoleSend = (raw) => ws.send(raw); // tests forge requests through it

function onBatch(msg) {
  if (msg.t === "batch") {
    for (const [topic, [message, rx]] of Object.entries(msg.topics)) {
      state.topics[topic] = message;
      state.received[topic] = rx;
      if (topic === "perception/tracks") state.undrawn.push(rx);
      if (topic === "policy/status") showPolicy(message);
      if (topic === "safety/status") showSafety(message);
      if (topic === "policy/input") showInput(message);
    }
    for (const event of msg.events) onEvent(event);
    dirty = true;
  } else {
    onEvent(msg);
  }
}

function onEvent(e) {
  if (e.t === "hello") hello(e);
  else if (e.t === "event") timeline(e.topic, e.message);
  else if (e.t === "reply") reply(e);
  else if (e.t === "health") showHealth(e);
  else if (e.t === "status") showStatus(e);
}

function hello(e) {
  Object.assign(state, {role: e.role, user: e.user, panels: e.panels});
  $("me").textContent = `${e.user} (${e.role})`;
  $("robot").textContent = `robot ${e.robot}`;
  $("logout").hidden = !e.login;
  $("logout").onclick = logOut;
  for (const el of document.querySelectorAll("[data-panel]")) {
    el.hidden = !e.panels.includes(el.dataset.panel);
  }
  // A monitor sees every panel and may press nothing: the server would refuse anyway.
  for (const b of document.querySelectorAll("button.act")) b.disabled = e.role !== "operator";
  if (e.role === "operator") send({do: "policy", request: {op: "list"}}, showChoices);
}

function reply(e) {
  const done = state.pending[e.id];
  delete state.pending[e.id];
  if (!e.ok) toast(e.error);
  if (done) done(e);
}

let toastTimer = 0;
function toast(text) {
  const t = $("toast");
  t.textContent = text;
  t.style.display = "block";
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { t.style.display = "none"; }, 4000);
}

// -- the scene -------------------------------------------------------------------

const PX_PER_M = 60;
// The RGB-D camera (services/sim/sensors.py RgbdConfig): 58 degrees wide, 0.5-4.5 m.
const RGBD_HALF_FOV = (58 / 2) * Math.PI / 180, RGBD_MIN = 0.5, RGBD_MAX = 4.5;
const BODY = 0.25;
let dirty = false;

function pose() {
  const o = state.topics["base/odom"];
  return o ? {x: o.x, y: o.y, th: o.theta} : {x: 0, y: 0, th: 0};
}
// Robot frame -> odom frame, with the latest odometry.
function toOdom(p, x, y) {
  const c = Math.cos(p.th), s = Math.sin(p.th);
  return [p.x + c * x - s * y, p.y + s * x + c * y];
}
function drawScene() {
  const cv = $("scene"), g = cv.getContext("2d"), W = cv.width, H = cv.height;
  const p = pose();
  const sx = (x) => W / 2 + (x - p.x) * PX_PER_M;
  const sy = (y) => H / 2 - (y - p.y) * PX_PER_M;
  g.fillStyle = "#0e1114"; g.fillRect(0, 0, W, H);
  g.strokeStyle = "#1f262d"; g.lineWidth = 1;
  for (let m = Math.floor(p.x - 6); m <= p.x + 6; m++) line(g, sx(m), 0, sx(m), H);
  for (let m = Math.floor(p.y - 6); m <= p.y + 6; m++) line(g, 0, sy(m), W, sy(m));

  if ($("show-trail").checked && state.trail.length > 1) {
    g.strokeStyle = "#4fc3f766"; g.lineWidth = 2; g.beginPath();
    state.trail.forEach(([x, y], i) => (i ? g.lineTo(sx(x), sy(y)) : g.moveTo(sx(x), sy(y))));
    g.stroke();
  }
  // The RGB-D cone, from the robot, in its heading.
  g.fillStyle = "#4fc3f71a"; g.strokeStyle = "#4fc3f755"; g.beginPath();
  const a0 = -p.th - RGBD_HALF_FOV, a1 = -p.th + RGBD_HALF_FOV;
  g.arc(sx(p.x), sy(p.y), RGBD_MAX * PX_PER_M, a0, a1);
  g.arc(sx(p.x), sy(p.y), RGBD_MIN * PX_PER_M, a1, a0, true);
  g.closePath(); g.fill(); g.stroke();

  const truth = state.topics["sim/truth"];
  if ($("show-truth").checked && truth) drawTruth(g, truth, p, sx, sy);
  const tracks = state.topics["perception/tracks"];
  const list = tracks ? tracks.tracks : [];
  for (const t of list) {
    const target = t.is_target || (tracks.target_id !== null && tracks.target_id === t.id);
    const [x, y] = toOdom(p, t.x, t.y);
    const [vx, vy] = toOdom({x: 0, y: 0, th: p.th}, t.vx, t.vy);
    g.fillStyle = target ? "#ff704399" : "#9ccc6566";
    g.strokeStyle = target ? "#ff7043" : "#9ccc65";
    g.lineWidth = target ? 3 : 1.5;
    g.beginPath(); g.arc(sx(x), sy(y), BODY * PX_PER_M, 0, 7); g.fill(); g.stroke();
    g.lineWidth = 2; line(g, sx(x), sy(y), sx(x + vx), sy(y + vy));
    g.fillStyle = "#dde3ea"; g.font = "12px system-ui";
    const speed = Math.hypot(t.vx, t.vy).toFixed(2);
    g.fillText(`#${t.id}${target ? " target" : ""} ${speed} m/s`, sx(x) + 14, sy(y) - 10);
  }
  // Raw detections over the tracks made of them, so both show.
  for (const [topic, color, square] of [["sensors/laser", "#ffee58", false], ["sensors/rgbd", "#f06292", true]]) {
    const d = state.topics[topic];
    if (!d || !$(topic === "sensors/laser" ? "show-laser" : "show-rgbd").checked) continue;
    g.fillStyle = color;
    for (const det of d.detections) {
      const [x, y] = toOdom(p, det.x, det.y);
      if (square) g.fillRect(sx(x) - 3, sy(y) - 3, 6, 6);
      else { g.beginPath(); g.arc(sx(x), sy(y), 2.5, 0, 7); g.fill(); }
    }
  }
  // The robot: a disc with its heading.
  g.fillStyle = "#4fc3f7"; g.strokeStyle = "#e1f5fe"; g.lineWidth = 2;
  g.beginPath(); g.arc(sx(p.x), sy(p.y), 0.25 * PX_PER_M, 0, 7); g.fill();
  const [hx, hy] = toOdom(p, 0.45, 0);
  line(g, sx(p.x), sy(p.y), sx(hx), sy(hy));

  const cmd = state.topics["base/cmd_vel"];
  $("scene-info").textContent =
    `${list.length} tracks` + (cmd ? ` · base v ${cmd.v.toFixed(2)} ω ${cmd.omega.toFixed(2)} (${cmd.limits.join(",") || "—"})` : "");
  const cvs = $("scene");
  cvs.dataset.robot = state.topics["base/odom"] ? "1" : "0";
  cvs.dataset.tracks = String(list.length);
}
function drawTruth(g, truth, p, sx, sy) {
  // World -> robot (the true pose) -> odom (the odometry's): drawn where the robot thinks.
  const r = truth.robot, c = Math.cos(r.theta), s = Math.sin(r.theta);
  const toRobot = (x, y) => [c * (x - r.x) + s * (y - r.y), -s * (x - r.x) + c * (y - r.y)];
  const at = (x, y) => { const [a, b] = toRobot(x, y); const [ox, oy] = toOdom(p, a, b); return [sx(ox), sy(oy)]; };
  g.strokeStyle = "#78909c"; g.lineWidth = 2; g.beginPath();
  [[0, 0], [truth.width, 0], [truth.width, truth.depth], [0, truth.depth], [0, 0]]
    .forEach(([x, y], i) => { const [u, v] = at(x, y); i ? g.lineTo(u, v) : g.moveTo(u, v); });
  g.stroke();
  g.lineWidth = 1.5; g.setLineDash([4, 3]);
  for (const person of truth.people) {
    const [u, v] = at(person.x, person.y);
    g.strokeStyle = person.id === truth.target_id ? "#ff7043" : "#b0bec5";
    g.beginPath(); g.arc(u, v, BODY * PX_PER_M, 0, 7); g.stroke();
  }
  g.setLineDash([]);
}
function line(g, x0, y0, x1, y1) { g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke(); }

function frame() {
  if (dirty) {
    dirty = false;
    const p = pose(), last = state.trail[state.trail.length - 1];
    if (state.topics["base/odom"] && (!last || Math.hypot(p.x - last[0], p.y - last[1]) > 0.02)) {
      state.trail.push([p.x, p.y]);
      if (state.trail.length > 600) state.trail.shift();
    }
    drawScene();
    const now = Date.now() / 1000;
    for (const rx of state.undrawn) state.latency.push((now - rx) * 1000);
    state.undrawn = [];
    if (state.latency.length > 5000) state.latency.splice(0, state.latency.length - 5000);
  }
  requestAnimationFrame(frame);
}

// -- policy input ----------------------------------------------------------------

const INPUT_COLOURS = [[14, 17, 20], [156, 204, 101], [255, 112, 67], [0, 0, 0]];
function showInput(m) {
  const bytes = Uint8Array.from(atob(m.pixels), (c) => c.charCodeAt(0));
  if (bytes.length * 4 < m.size * m.size) return;
  const small = new ImageData(m.size, m.size);
  for (let i = 0; i < m.size * m.size; i++) {
    const [r, gr, b] = INPUT_COLOURS[(bytes[i >> 2] >> ((i & 3) * 2)) & 3];
    small.data.set([r, gr, b, 255], i * 4);
  }
  const off = new OffscreenCanvas(m.size, m.size);
  off.getContext("2d").putImageData(small, 0, 0);
  const g = $("input").getContext("2d");
  g.imageSmoothingEnabled = false;
  g.drawImage(off, 0, 0, 256, 256);
  g.strokeStyle = "#4fc3f7"; // the robot, at the image's centre, facing up
  line(g, 128, 128, 128, 116);
  $("input-info").textContent = `${m.policy} · ${m.size}×${m.size} over ${m.x_max - m.x_min} m`;
}

// -- policy ----------------------------------------------------------------------

const short = (h) => (h ? h.slice(0, 12) : "—");
function dl(id, rows) {
  $(id).innerHTML = "";
  for (const [k, v, cls] of rows) {
    const dt = document.createElement("dt"), dd = document.createElement("dd");
    dt.textContent = k; dd.textContent = v; if (cls) dd.className = cls;
    $(id).append(dt, dd);
  }
}
function showPolicy(s) {
  dl("policy-status", [
    ["active", s.active], ["artifact", short(s.active_artifact)],
    ["shadow", s.shadow || "—"], ["shadow artifact", short(s.shadow_artifact)],
    ["divergence", s.shadow_divergence === null || s.shadow_divergence === undefined ? "—" : s.shadow_divergence.toFixed(3)],
    ["latency", `p50 ${s.latency_p50_ms.toFixed(1)} ms · p99 ${s.latency_p99_ms.toFixed(1)} ms`],
    ["ticks", `${s.ticks} (${s.overruns} overruns, ${s.errors} errors)`],
    ["last swap", s.last_swap || "—"], ["last error", s.last_error || "—", s.last_error ? "bad" : ""],
  ]);
  $("panel-policy").dataset.active = s.active;
}
function showChoices(e) {
  if (!e.ok) return;
  const box = $("policy-choices");
  box.innerHTML = "";
  const operator = state.role === "operator";
  const add = (label, request) => {
    const b = document.createElement("button");
    b.textContent = label; b.className = "act"; b.disabled = !operator;
    b.onclick = () => policyOp(request);
    box.append(b);
  };
  for (const p of e.data.policies) {
    add(`use ${p.name}`, {op: "use", policy: p.name});
    add(`shadow ${p.name}`, {op: "shadow", policy: p.name});
  }
  for (const a of e.data.artifacts) add(`use ${a.policy}@${a.artifact}`, {op: "use", policy: `${a.policy}@${a.artifact}`});
}
function policyOp(request) {
  $("policy-reply").textContent = `${request.op} ${request.policy || ""}…`;
  send({do: "policy", request}, (e) => {
    $("policy-reply").textContent = e.ok
      ? `${request.op}: ${e.data.pending ? "pending" : e.data.changed === false ? "no change" : "done"} (${e.data.active || ""}${e.data.latency_ms ? ", " + e.data.latency_ms.toFixed(0) + " ms" : ""})`
      : `refused: ${e.error}`;
  });
}

// -- safety ----------------------------------------------------------------------

function showSafety(s) {
  const zones = s.reasons.filter((r) => r.includes("zone") || r === "hard_stop");
  dl("safety-status", [
    ["state", s.state, `state-${s.state}`], ["winning source", s.source || "—"],
    ["e-stop", s.estop_latched ? "LATCHED" : "released", s.estop_latched ? "bad" : "good"],
    ["limits", s.reasons.join(", ") || "—"], ["zones", zones.join(", ") || "—"],
    ["nearest person", s.nearest_person === null ? "—" : `${s.nearest_person.toFixed(2)} m`],
  ]);
  $("panel-safety").dataset.state = s.state;
}

// -- health and status -------------------------------------------------------------

function showStatus(e) {
  const r = e["recorder/control"] || {};
  $("recorder-status").textContent = r.error ? r.error
    : r.recording ? `recording ${r.name}: ${r.file} (${(r.bytes / 1e6).toFixed(1)} MB, ${r.messages} msgs, ${r.dropped} dropped)`
    : "not recording";
  const s = e["safety/control"];
  if (s && s.estop_latched) $("safety-status").title = `e-stop by ${s.estop_origin}: ${s.estop_reason}`;
}
function showHealth(e) {
  const snap = e.top;
  const body = $("services").tBodies[0];
  body.innerHTML = "";
  for (const [name, s] of Object.entries(snap.services)) {
    const row = body.insertRow();
    cells(row, [name, s.alive ? (s.duplicate ? "DUPLICATE" : "alive") : "GONE",
      s.uptime_s === null || s.uptime_s === undefined ? "—" : `${s.uptime_s.toFixed(0)} s`, s.pid || ""]);
    row.className = s.alive && !s.duplicate ? "" : "bad";
  }
  const topics = $("topics").tBodies[0];
  topics.innerHTML = "";
  for (const [name, t] of Object.entries(snap.topics)) {
    const row = topics.insertRow();
    const silent = !t.count;
    cells(row, [name, silent ? t.expected || "—" : `${t.rate_hz.toFixed(1)} Hz`,
      t.age_s === null ? "—" : `${t.age_s.toFixed(2)} s`, t.count, t.bad, t.rejected, t.dropped], 2);
    if (t.bad || t.rejected || t.dropped) row.className = "bad";
  }
  const c = e.console, mine = c.outboxes.find((o) => o.user === state.user) || {};
  $("console-stats").textContent = `console: ${c.browsers} browsers; this one: ${mine.batches || 0} batches, ` +
    `${mine.coalesced || 0} coalesced, ${mine.dropped || 0} dropped; ${c.bad} bad samples`;
}
function cells(row, values, numFrom = 99) {
  values.forEach((v, i) => { const td = row.insertCell(); td.textContent = v; if (i >= numFrom) td.className = "num"; });
}

// -- timeline ----------------------------------------------------------------------

function timeline(topic, m) {
  state.events.push({topic, m, at: Date.now()});
  if (state.events.length > 200) state.events.shift();
  const li = document.createElement("li");
  const t = m.header.stamp.toFixed(1);
  if (topic === "trial/feedback") {
    li.className = "feedback-event";
    li.textContent = `${t} s · feedback ${m.pressed ? "press" : "release"} (${m.visitor})`;
  } else {
    li.className = m.kind === "swap" ? "swap" : "";
    li.textContent = `${t} s · ${m.kind}${m.message ? ": " + m.message : ""}` +
      (m.kind === "swap" ? ` (${m.data.from_policy} → ${m.data.to_policy})` : "");
  }
  $("timeline").prepend(li);
  drawStrip();
}
function drawStrip() {
  // The last two minutes, newest at the right: a tick per event, swaps tall.
  const cv = $("timeline-strip"), g = cv.getContext("2d"), now = Date.now(), span = 120000;
  g.fillStyle = "#0e1114"; g.fillRect(0, 0, cv.width, cv.height);
  for (const e of state.events) {
    const x = cv.width - ((now - e.at) / span) * cv.width;
    if (x < 0) continue;
    const swap = e.topic === "trial/event" && e.m.kind === "swap";
    g.strokeStyle = e.topic === "trial/feedback" ? "#ce93d8" : swap ? "#ffca28" : "#78909c";
    g.lineWidth = swap ? 3 : 1;
    line(g, x, swap ? 2 : 14, x, cv.height - 2);
  }
}
setInterval(drawStrip, 1000);

// -- buttons ---------------------------------------------------------------------

$("estop").onclick = () => send({do: "safety", request: {op: "estop", reason: `console e-stop by ${state.user}`}});
$("reset").onclick = () => { $("reset-confirm-box").hidden = false; };
$("reset-cancel").onclick = () => { $("reset-confirm-box").hidden = true; };
$("reset-confirm").onclick = () => {
  $("reset-confirm-box").hidden = true;
  send({do: "safety", request: {op: "reset", reason: `console reset by ${state.user}`}});
};
$("policy-list").onclick = () => send({do: "policy", request: {op: "list"}}, showChoices);
$("policy-promote").onclick = () => policyOp({op: "promote"});
$("policy-unshadow").onclick = () => policyOp({op: "shadow", policy: null});
for (const op of ["start", "stop", "split"]) {
  $(`recorder-${op}`).onclick = () => {
    const request = {op};
    if (op === "start" && $("recorder-name").value) request.name = $("recorder-name").value;
    send({do: "recorder", request}, (e) => e.ok && toast(`recorder ${op}: ${e.data.name || e.data.file || "done"}`));
  };
}

// The bad-behaviour button: down while held (mouse, touch or pen), up when let go.
const fb = $("feedback");
let pressed = false;
function press(down) {
  if (down === pressed) return;
  pressed = down;
  if (down) state.presses++;
  fb.classList.toggle("pressed", down);
  $("feedback-state").textContent = `${down ? "PRESSED" : "released"} · ${state.presses} presses`;
  send({do: "feedback", pressed: down});
}
fb.addEventListener("pointerdown", (e) => { fb.setPointerCapture(e.pointerId); press(true); });
for (const ev of ["pointerup", "pointercancel", "lostpointercapture"]) fb.addEventListener(ev, () => press(false));
window.addEventListener("blur", () => press(false));

// -- teleop ----------------------------------------------------------------------

const TELEOP = {v: 0.4, back: 0.2, omega: 0.8, dead: 0.15};
const held = new Set();
const KEYS = {ArrowUp: "f", KeyW: "f", ArrowDown: "b", KeyS: "b", ArrowLeft: "l", KeyA: "l", ArrowRight: "r", KeyD: "r"};
window.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT" || !KEYS[e.code] || !state.panels.includes("teleop")) return;
  e.preventDefault();
  held.add(KEYS[e.code]);
});
window.addEventListener("keyup", (e) => { if (KEYS[e.code]) held.delete(KEYS[e.code]); });
window.addEventListener("blur", () => held.clear());
function teleopCommand() {
  let v = 0, w = 0, how = "";
  if (held.size) {
    v = (held.has("f") ? TELEOP.v : 0) - (held.has("b") ? TELEOP.back : 0);
    w = (held.has("l") ? TELEOP.omega : 0) - (held.has("r") ? TELEOP.omega : 0);
    how = "keys";
  }
  for (const pad of navigator.getGamepads ? navigator.getGamepads() : []) {
    if (!pad) continue;
    const [ax, ay] = pad.axes;
    if (Math.abs(ax) > TELEOP.dead || Math.abs(ay) > TELEOP.dead) {
      v = -ay * (ay < 0 ? TELEOP.v : TELEOP.back);
      w = -ax * TELEOP.omega;
      how = `gamepad ${pad.id}`;
    }
  }
  return how ? {v, omega: w, how} : null;
}
// 10 Hz while held; nothing when let go: safety's freshness (250 ms) hands back to the policy.
setInterval(() => {
  if (state.role !== "operator") return;
  const c = teleopCommand();
  $("teleop-state").textContent = c ? `driving (${c.how}): v ${c.v.toFixed(2)} ω ${c.omega.toFixed(2)}` : "idle";
  if (c && ws && ws.readyState === WebSocket.OPEN) send({do: "teleop", v: c.v, omega: c.omega});
}, 100);

connect();
requestAnimationFrame(frame);
