// vlacell operator console: plain JavaScript, no build step, no dependency.
// Polls /api/state (10 Hz) and /api/episodes (every 3 s); drives the arm over the /ws/teleop socket with the
// Gamepad API or the keyboard. The server maps frames to twists (vlacell.console.teleop): this page only reads
// the controls. Deadman: frames are sent only while the page has focus; losing it sends "release".
"use strict";

const $ = (id) => document.getElementById(id);
const state = { last: null, teleop: null, cameras: new Set(), gripper: "open", lastA: false, keys: new Set(),
  seq: 0, rateHz: 20, timer: null };

// The cell's access token (when its control planes need one): asked once, kept for this browser tab only.
function token() { return sessionStorage.getItem("vlacell-token"); }
function withToken(url) {
  const t = token();
  return t ? `${url}${url.includes("?") ? "&" : "?"}token=${encodeURIComponent(t)}` : url;
}

async function api(method, path, body, retried) {
  const init = { method, headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  if (token()) init.headers.Authorization = `Bearer ${token()}`;
  const response = await fetch(path, init);
  if (response.status === 401 && !retried) {
    const entered = window.prompt("This cell needs its access token (the file `vlacell security init` wrote):");
    if (entered) {
      sessionStorage.setItem("vlacell-token", entered.trim());
      return api(method, path, body, true);
    }
  }
  let data = null;
  try { data = await response.json(); } catch (e) { data = null; }
  if (!response.ok) {
    let detail = data && data.detail !== undefined ? data.detail : response.statusText;
    if (Array.isArray(detail)) detail = detail.map((d) => `${(d.loc || []).join(".")}: ${d.msg}`).join("; ");
    throw new Error(`${response.status}: ${typeof detail === "string" ? detail : JSON.stringify(detail)}`);
  }
  return data;
}

function chip(el, text, kind) {
  el.textContent = text;
  el.className = "chip" + (kind ? " " + kind : "");
}

function mm(v) { return (v * 1000).toFixed(1); }

// -- the cell's state ---------------------------------------------------------------------------------------

function render(s) {
  state.last = s;
  $("cell").textContent = "cell " + s.cell;
  const r = s.robot;
  document.body.classList.toggle("estopped", Boolean(r && r.estop_latched));
  if (!r) {
    chip($("authority"), "no robot", "bad");
    chip($("mode"), "?", "");
    chip($("safety"), "no robot state", "bad");
  } else {
    chip($("authority"), r.authority.toUpperCase(), r.authority === "teleop" ? "teleop" : "");
    chip($("mode"), r.mode, r.mode === "estop" ? "bad" : "");
    if (r.estop_latched) chip($("safety"), "E-STOP LATCHED", "bad");
    else if (r.protective_stop) chip($("safety"), "PROTECTIVE STOP", "bad");
    else if (r.safety_reasons.length && r.safety_reasons.every((t) => t.startsWith("watchdog")))
      chip($("safety"), "holding (no command)", "");
    else if (r.safety_reasons.length) chip($("safety"), "limited", "warn");
    else chip($("safety"), "safety ok", "ok");
    $("estop-reset").hidden = !r.estop_latched;
    const p = r.tcp_position_m;
    $("tcp").textContent = `${mm(p[0])}  ${mm(p[1])}  ${mm(p[2])} mm`;
    $("gripper").textContent = `${mm(r.gripper_position_m)} mm open per finger`;
    $("speed").textContent = `${(r.tcp_speed_mps * 1000).toFixed(0)} mm/s`;
    const a = r.applied_linear_mps;
    $("applied").textContent = `${mm(a[0])}  ${mm(a[1])}  ${mm(a[2])} mm/s`;
    const reasons = $("reasons");
    reasons.replaceChildren(...r.safety_reasons.map((t) => Object.assign(document.createElement("li"), { textContent: t })));
    const teleop = r.authority === "teleop";
    if (teleop && state.teleop && state.teleop.readyState === 1 && $("teleop-link").className.includes("warn")) {
      linkChip("connected", "ok");  // a warning from before the hand-over reached the robot no longer holds
    }
    $("take").hidden = teleop;
    $("give").hidden = !teleop;
  }
  const e = s.episode;
  $("episode-running").hidden = !e;
  $("episode-form").hidden = Boolean(e);
  if (e) {
    $("episode-task").textContent = e.task;
    $("episode-elapsed").textContent = `${e.elapsed_s.toFixed(1)} s`;
    $("episode-id").textContent = e.id;
  }
  const services = $("services");
  services.replaceChildren(...Object.entries(s.services).map(([name, h]) => {
    const li = document.createElement("li");
    li.dataset.service = name;
    li.dataset.ready = String(h.ready);
    const dot = Object.assign(document.createElement("span"), { className: "dot " + (h.ready ? "ok" : "bad") });
    const label = Object.assign(document.createElement("strong"), { textContent: name });
    const detail = Object.assign(document.createElement("span"), { className: "detail", textContent: h.detail });
    li.append(dot, label, detail);
    return li;
  }));
  state.rateHz = s.teleop.rate_hz;
}

async function poll() {
  try {
    render(await api("GET", "/api/state"));
  } catch (e) {
    chip($("safety"), "console unreachable", "bad");
  }
  setTimeout(poll, 100);
}

async function loadCameras() {
  try {
    const body = await api("GET", "/api/cameras");
    const names = Object.keys(body.cameras || {});
    for (const name of names) {
      if (state.cameras.has(name)) continue;
      state.cameras.add(name);
      const tile = Object.assign(document.createElement("figure"), { className: "camera" });
      tile.style.margin = "0";
      const img = document.createElement("img");
      img.alt = `camera ${name}`;
      img.dataset.camera = name;
      img.src = `/api/cameras/${encodeURIComponent(name)}/stream`;
      img.onerror = () => setTimeout(() => { img.src = `/api/cameras/${encodeURIComponent(name)}/stream?t=${Date.now()}`; }, 2000);
      tile.append(img, Object.assign(document.createElement("figcaption"), { className: "name", textContent: name }));
      $("cameras").append(tile);
    }
    $("cameras-empty").hidden = names.length > 0;
    if (!names.length) setTimeout(loadCameras, 2000);
  } catch (e) {
    $("cameras-empty").textContent = `camera service: ${e.message}`;
    setTimeout(loadCameras, 2000);
  }
}

function size(bytes) {
  if (bytes > 1e6) return `${(bytes / 1e6).toFixed(1)} MB`;
  return `${(bytes / 1e3).toFixed(0)} kB`;
}

async function refreshEpisodes() {
  try {
    const body = await api("GET", "/api/episodes");
    $("episodes").replaceChildren(...body.episodes.slice(0, 50).map((ep) => {
      const tr = document.createElement("tr");
      tr.dataset.episode = ep.id;
      const cells = [ep.id, ep.task, ep.outcome || ep.status, ep.duration_s == null ? "–" : `${ep.duration_s.toFixed(1)} s`,
        size(ep.file_size_bytes)];
      for (const [i, text] of cells.entries()) {
        tr.append(Object.assign(document.createElement("td"), { textContent: text, className: i >= 3 ? "num" : "" }));
      }
      const link = document.createElement("td");
      if (ep.status !== "recording") {
        link.append(Object.assign(document.createElement("a"), { href: withToken(`/api/episodes/${encodeURIComponent(ep.id)}/mcap`),
          textContent: "download", download: `${ep.id}.mcap` }));
      }
      tr.append(link);
      return tr;
    }));
  } catch (e) { /* the recorder is down: the services card says so */ }
}

async function loadEpisodes() {
  await refreshEpisodes();
  setTimeout(loadEpisodes, 3000);
}

// -- episode and safety controls ------------------------------------------------------------------------------

function message(text, info) {
  const el = $("episode-message");
  el.textContent = text;
  el.className = "message" + (info ? " info" : "");
}

$("episode-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const body = { task: $("task").value.trim() };
  const seed = $("seed").value.trim();
  if (seed !== "") body.seed = Number(seed);
  try {
    const ep = await api("POST", "/api/episodes", body);
    message(`started ${ep.id}`, true);
    loadEpisodesSoon();
  } catch (e) { message(`start refused: ${e.message}`); }
});

async function stopEpisode(outcome) {
  const e = state.last && state.last.episode;
  if (!e) return;
  try {
    await api("POST", `/api/episodes/${encodeURIComponent(e.id)}/stop`, { outcome });
    message(`stopped ${e.id}: ${outcome}`, true);
    loadEpisodesSoon();
  } catch (err) { message(`stop refused: ${err.message}`); }
}
for (const outcome of ["success", "failure", "aborted"]) {
  $(`stop-${outcome}`).addEventListener("click", () => stopEpisode(outcome));
}
function loadEpisodesSoon() { setTimeout(refreshEpisodes, 300); }

async function estop() {
  sendRelease();
  try { await api("POST", "/api/estop", { reason: "E-stop button on the console" }); } catch (e) { /* bus path */ }
}
$("estop").addEventListener("click", estop);
$("estop-reset").addEventListener("click", async () => { try { await api("POST", "/api/estop/reset"); } catch (e) {} });

// -- teleoperation ---------------------------------------------------------------------------------------------

function linkChip(text, kind) { chip($("teleop-link"), text, kind); }

function connect(attempt = 0) {
  if (state.teleop && state.teleop.readyState <= 1) return;
  const url = withToken(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/teleop`);
  const ws = new WebSocket(url);
  state.teleop = ws;
  state.seq = 0;
  linkChip("connecting", "warn");
  ws.onopen = () => linkChip("connected", "ok");
  ws.onclose = (event) => {
    if (state.teleop === ws) state.teleop = null;
    // busy: another link is open, or this page's previous one is still closing: try again for a few seconds
    if (event.code === 4409 && attempt < 10 && state.last && state.last.robot && state.last.robot.authority === "teleop") {
      linkChip("waiting for the previous link to close", "warn");
      setTimeout(() => connect(attempt + 1), 300);
      return;
    }
    const why = { 4409: `busy: ${event.reason}`, 4401: "refused: the access token is missing or wrong" }[event.code];
    linkChip(why || "not connected", why ? "bad" : "");
  };
  ws.onmessage = (event) => {
    try {
      const m = JSON.parse(event.data);
      if (m.type === "error") linkChip(m.detail, "warn");
    } catch (e) { /* ignore */ }
  };
}

function disconnect() {
  if (state.teleop) {
    sendRelease();
    state.teleop.close();
    state.teleop = null;
  }
}

$("take").addEventListener("click", async () => {
  try {
    await api("POST", "/api/authority", { authority: "teleop" });
    connect();
  } catch (e) { linkChip(`refused: ${e.message}`, "bad"); }
});
$("give").addEventListener("click", async () => {
  disconnect();
  try { await api("POST", "/api/authority", { authority: "policy" }); } catch (e) { linkChip(`refused: ${e.message}`, "bad"); }
});

function typing() {
  const el = document.activeElement;
  return el && (el.tagName === "INPUT" || el.tagName === "TEXTAREA");
}

const KEYS = new Set(["w", "s", "a", "d", "r", "f", "q", "e", "i", "k", "j", "l", "arrowup", "arrowdown",
  "arrowleft", "arrowright", " "]);
window.addEventListener("keydown", (event) => {
  if (event.key === "Escape") { estop(); return; }
  if (typing()) return;
  const key = event.key.toLowerCase();
  if (!KEYS.has(key)) return;
  event.preventDefault();
  if (key === " " && !event.repeat) state.gripper = state.gripper === "open" ? "closed" : "open";
  state.keys.add(key);
});
window.addEventListener("keyup", (event) => {
  const key = event.key.toLowerCase();
  state.keys.delete(key);
  if (KEYS.has(key) && !typing()) event.preventDefault();  // Space must not also press a focused button
});
window.addEventListener("blur", () => { state.keys.clear(); sendRelease(); });
document.addEventListener("visibilitychange", () => { if (document.hidden) { state.keys.clear(); sendRelease(); } });

function gamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const pad of pads) if (pad && pad.connected) return pad;
  return null;
}

function readControls() {
  const pad = gamepad();
  if (pad) {
    const b = (i) => (pad.buttons[i] ? pad.buttons[i] : { pressed: false, value: 0 });
    const a = b(0).pressed;
    if (a && !state.lastA) state.gripper = state.gripper === "open" ? "closed" : "open";
    state.lastA = a;
    const ax = (i) => Math.max(-1, Math.min(1, pad.axes[i] || 0));
    return { source: "gamepad", lx: ax(0), ly: ax(1), rx: ax(2), ry: ax(3), lt: b(6).value, rt: b(7).value,
      lb: b(4).pressed, rb: b(5).pressed, name: pad.id };
  }
  const k = (...names) => names.some((n) => state.keys.has(n));
  const axis = (neg, pos) => (pos ? 1 : 0) - (neg ? 1 : 0);
  return { source: "keyboard", lx: axis(k("a", "arrowleft"), k("d", "arrowright")),
    ly: axis(k("w", "arrowup"), k("s", "arrowdown")), rx: axis(k("j"), k("l")), ry: axis(k("i"), k("k")),
    lt: k("f") ? 1 : 0, rt: k("r") ? 1 : 0, lb: k("q"), rb: k("e"), name: "keyboard" };
}

function sendRelease() {
  if (state.teleop && state.teleop.readyState === 1) state.teleop.send(JSON.stringify({ type: "release" }));
}

function drawBars(c) {
  const rows = [["x", -c.ly], ["y", -c.lx], ["z", c.rt - c.lt], ["roll", c.rx], ["pitch", -c.ry],
    ["yaw", (c.lb ? 1 : 0) - (c.rb ? 1 : 0)]];
  const bars = $("bars");
  if (!bars.children.length) {
    for (const [name] of rows) {
      bars.append(Object.assign(document.createElement("span"), { textContent: name }));
      const track = Object.assign(document.createElement("div"), { className: "bar-track" });
      track.append(Object.assign(document.createElement("div"), { className: "bar-fill" }));
      bars.append(track);
    }
  }
  const fills = bars.querySelectorAll(".bar-fill");
  rows.forEach(([, v], i) => {
    const w = Math.min(1, Math.abs(v)) * 50;
    fills[i].style.left = v >= 0 ? "50%" : `${50 - w}%`;
    fills[i].style.width = `${w}%`;
  });
}

function tick() {
  const c = readControls();
  $("teleop-input").textContent = `input: ${c.source === "gamepad" ? c.name : "keyboard (no gamepad)"}, gripper ${state.gripper}`;
  drawBars(c);
  const ws = state.teleop;
  if (ws && ws.readyState === 1 && document.hasFocus() && !document.hidden) {
    state.seq += 1;
    ws.send(JSON.stringify({ type: "pad", seq: state.seq, lx: c.lx, ly: c.ly, rx: c.rx, ry: c.ry,
      lt: c.lt, rt: c.rt, lb: c.lb, rb: c.rb, gripper: state.gripper, source: c.source }));
  }
  state.timer = setTimeout(tick, 1000 / state.rateHz);
}

poll();
loadCameras();
loadEpisodes();
tick();
