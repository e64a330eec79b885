// The operator's dashboard: wires the link (link.js) and the map (mapview.js) to the page.
// The token lives in this tab only: read from the login form or from the URL's #token=
// fragment (which is then removed from the address bar), kept in sessionStorage so that a
// reload of this tab reconnects, and never sent anywhere but in the hello.

import { RobotLink } from "./link.js";
import { MapView } from "./mapview.js";

const $ = (id) => document.getElementById(id);
const TOKEN_KEY = "snake-dashboard-token";
const MAX_EVENTS = 200;

const wsUrl = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/`;
const state = { role: null, status: null, login: null, toastTimer: 0, clockOffsetS: null };

// ------------------------------------------------------------------ map
const map = new MapView($("map"), {
  onClick: (x, y) => setGoal(x, y),
  onCursor: (x, y) => { $("cursor").textContent = `x ${x.toFixed(2)} m  y ${y.toFixed(2)} m`; },
});
$("zoom-in").onclick = () => map.zoom(1.4);
$("zoom-out").onclick = () => map.zoom(1 / 1.4);
$("fit").onclick = () => { map.autoFit = true; map.follow = false; map.fit(); };
$("centre").onclick = () => {
  map.follow = true;
  map.autoFit = false;
  if (map.pose) map.setPose(map.pose);
};

// ------------------------------------------------------------------ messages to the operator
function toast(text, kind = "") {
  const t = $("toast");
  t.textContent = text;
  t.className = `toast ${kind}`;
  t.hidden = false;
  clearTimeout(state.toastTimer);
  state.toastTimer = setTimeout(() => { t.hidden = true; }, kind === "bad" ? 6000 : 3000);
}

function addEvent(kind, message, stamp) {
  const li = document.createElement("li");
  li.className = `ev-${kind}`; // prefixed: an event kind is no class of the page's own
  const t = document.createElement("span");
  t.className = "t";
  // robot stamps shown on this computer's clock (welcome says where the robot's clock stands)
  const ms = stamp === undefined || state.clockOffsetS === null ? Date.now() : (stamp + state.clockOffsetS) * 1000;
  t.textContent = new Date(ms).toLocaleTimeString();
  const k = document.createElement("span");
  k.className = "k";
  k.textContent = kind.replaceAll("_", " ");
  li.append(t, k, document.createTextNode(message));
  const list = $("events");
  list.prepend(li);
  while (list.children.length > MAX_EVENTS) list.lastChild.remove();
}

async function send(type, fields = {}, okText = "") {
  try {
    const result = await link.command(type, fields);
    if (okText) toast(okText, "ok");
    return result;
  } catch (err) {
    const text = `${type} refused: ${err.message}`;
    toast(text, "bad");
    addEvent("refused", `${type}: ${err.message} (${err.code})`);
    return undefined;
  }
}

// ------------------------------------------------------------------ commands
async function setGoal(x, y) {
  const goal = [Math.round(x * 1000) / 1000, Math.round(y * 1000) / 1000];
  map.setPendingGoal(goal);
  const result = await send("set_goal", { x_m: goal[0], y_m: goal[1] }, `goal (${goal[0].toFixed(2)}, ${goal[1].toFixed(2)}) sent`);
  if (result === undefined) map.setPendingGoal(null);
}

function estop() {
  if (!link.up) {
    toast("the link is down: the e-stop was NOT sent", "bad");
    return;
  }
  send("estop", {}, "e-stop sent");
}

$("estop").addEventListener("click", estop);
document.addEventListener("keydown", (e) => {
  if (e.code !== "Space" || e.repeat) return;
  const tag = document.activeElement ? document.activeElement.tagName : "";
  if (tag === "INPUT" || tag === "SELECT" || tag === "TEXTAREA" || $("login").open) return;
  e.preventDefault();
  if (document.activeElement instanceof HTMLElement) document.activeElement.blur();
  estop();
});
document.addEventListener("keyup", (e) => {
  // a focused button would take the space bar's keyup as a click: the space bar only e-stops
  const tag = document.activeElement ? document.activeElement.tagName : "";
  if (e.code === "Space" && tag !== "INPUT" && tag !== "SELECT" && tag !== "TEXTAREA") e.preventDefault();
});
for (const b of document.querySelectorAll("[data-cmd]")) {
  b.addEventListener("click", () => send(b.dataset.cmd, {}, `${b.dataset.cmd.replaceAll("_", " ")} sent`));
}
$("continue").onclick = () => send("set_mode", { mode: "navigate" }, "on to the goal");
$("set-mode").onclick = () => send("set_mode", { mode: $("mode-select").value }, `mode ${$("mode-select").value}`);
$("save-map").onclick = async () => {
  const r = await send("save_map");
  if (r !== undefined) toast(`map saved${r && r.path ? ` to ${r.path}` : ""}`, "ok");
};

function numberFields(form) {
  const fields = {};
  for (const input of form.querySelectorAll("input")) {
    if (input.value.trim() === "") continue;
    const v = Number(input.value);
    if (!Number.isFinite(v)) {
      toast(`${input.name}: not a number`, "bad");
      return null;
    }
    fields[input.name] = v;
  }
  if (Object.keys(fields).length === 0) {
    toast("fill in at least one value", "bad");
    return null;
  }
  return fields;
}

for (const [id, type] of [["gait", "set_gait"], ["steering", "set_steering"]]) {
  $(id).addEventListener("submit", async (e) => {
    e.preventDefault();
    const fields = numberFields(e.target);
    if (fields) await send(type, fields, `${id} set`);
  });
}

$("control").onclick = async () => {
  if (state.role === "operator") {
    const r = await send("release", {}, "control released: you are an observer");
    if (r !== undefined) setRole("observer");
  } else if (state.login) {
    // the protocol grants a role in the hello: take control = a new session as operator
    state.login.role = "operator";
    link.start(state.login.token, "operator", state.login.name);
  }
};

$("logout").onclick = () => {
  sessionStorage.removeItem(TOKEN_KEY);
  state.login = null;
  link.stop();
  showLogin("");
};

// ------------------------------------------------------------------ the page's state
function setRole(role) {
  state.role = role;
  $("role").textContent = role || "not connected";
  const operator = role === "operator";
  for (const el of document.querySelectorAll(".op")) el.disabled = !operator;
  const control = $("control");
  control.disabled = !role;
  control.textContent = operator ? "release control" : "take control";
  document.body.dataset.role = role || "";
}

function setLink(s, detail) {
  const el = $("link");
  el.dataset.state = s;
  el.className = `pill link ${s}`;
  el.textContent = s === "up" ? "connected" : s === "connecting" ? "connecting…" : "link down";
  el.title = detail || "";
  $("s-link").textContent = detail ? `${s}: ${detail}` : s;
  const wasUp = state.linkUp;
  state.linkUp = s === "up";
  document.body.classList.toggle("stale", !state.linkUp && state.lastRx !== undefined);
  const banner = $("banner");
  if (state.linkUp || state.lastRx === undefined) {
    banner.hidden = true;
  } else {
    const since = new Date(state.lastRx).toLocaleTimeString();
    banner.textContent = `link down${detail ? ` (${detail})` : ""}: reconnecting. What is shown is from ${since}.`;
    banner.hidden = false;
  }
  if (wasUp && !state.linkUp) addEvent("link_down", detail || "");
  if (s !== "up") setRole(null);
}

const fmt = (v, digits, unit) => (v === null || v === undefined ? "–" : `${v.toFixed(digits)} ${unit}`);

function showStatus(s) {
  // the robot's service restarted (its uptime went back): the old trail is another session's
  if (state.uptimeS !== undefined && s.uptime_s + 1 < state.uptimeS) map.clearTrail();
  state.uptimeS = s.uptime_s;
  state.status = s;
  const mode = $("mode");
  mode.textContent = s.mode;
  mode.className = `pill mode mode-${s.mode}`;
  const es = $("s-estop");
  es.textContent = s.estopped ? "ENGAGED" : "off";
  es.className = s.estopped ? "bad" : "";
  const button = $("estop");
  button.classList.toggle("engaged", s.estopped);
  button.textContent = s.estopped ? "E\u2011STOPPED" : "E\u2011STOP";
  $("s-battery").textContent = fmt(s.battery_v, 2, "V");
  const faults = $("s-faults");
  faults.textContent = s.faults.length ? s.faults.join(", ") : "none";
  faults.className = s.faults.length ? "bad" : "good";
  const devices = $("s-devices");
  const entries = Object.entries(s.devices || {});
  devices.textContent = entries.length ? entries.map(([d, st]) => `${d} ${st}`).join(", ") : "–";
  devices.className = entries.some(([, st]) => st !== "running") ? "warn" : "good";
  $("s-speed").textContent = s.speed_mps === null ? "–" : `${(s.speed_mps * 100).toFixed(1)} cm/s`;
  $("s-xtrack").textContent = s.cross_track_m === null ? "–" : `${(s.cross_track_m * 100).toFixed(1)} cm`;
  $("s-goal").textContent = s.goal ? `(${s.goal[0].toFixed(2)}, ${s.goal[1].toFixed(2)})` : "none";
  $("s-target").textContent = s.target ? `(${s.target[0].toFixed(2)}, ${s.target[1].toFixed(2)})` : "none";
  $("s-loop").textContent = `${s.loop_lateness_p99_ms.toFixed(2)} / ${s.loop_lag_ms.toFixed(2)} ms`;
  $("s-operator").textContent = s.operator_present ? "present" : "none";
  $("s-uptime").textContent = `${Math.floor(s.uptime_s / 60)} min ${Math.floor(s.uptime_s % 60)} s`;
  map.setGoal(s.goal);
  map.setTarget(s.target || null);
}

// ------------------------------------------------------------------ the link
const link = new RobotLink(wsUrl, {
  onState: setLink,
  onWelcome: (w) => {
    state.clockOffsetS = Date.now() / 1000 - w.server_time_s;
    map.newSession();
    $("robot-name").textContent = w.robot_name;
    document.title = `${w.robot_name}: dashboard`;
    setRole(w.role);
    addEvent("connected", `as ${w.role}`);
  },
  onRefused: (text, final, code) => {
    if (final) {
      sessionStorage.removeItem(TOKEN_KEY);
      showLogin(text);
    } else {
      toast(`${text}`, "bad");
      addEvent("refused", text);
      if (code === 4005 && state.login) state.login.role = "observer";
    }
  },
  onTiles: (msg, tiles) => { state.lastRx = Date.now(); map.applyMap(msg, tiles); },
  onMessage: (msg) => {
    state.lastRx = Date.now();
    switch (msg.type) {
      case "status": showStatus(msg); break;
      case "pose":
        map.setPose(msg);
        $("s-pose").textContent = `(${msg.x_m.toFixed(2)}, ${msg.y_m.toFixed(2)}) ${(msg.yaw_rad * 180 / Math.PI).toFixed(0)}°`;
        break;
      case "scan": map.setScan(msg); break;
      case "path": map.setPath(msg); break;
      case "event": addEvent(msg.kind, msg.message, msg.stamp_s); break;
      default: break; // joints: not shown
    }
  },
});
window.snakeDashboard = { map, link, state }; // for the browser tests and the console

// ------------------------------------------------------------------ login
function showLogin(error) {
  $("login-error").textContent = error || "";
  const d = $("login");
  if (!d.open) d.showModal();
  $("token").focus();
}

function login(token, role, name) {
  state.login = { token, role, name };
  sessionStorage.setItem(TOKEN_KEY, JSON.stringify({ token, role, name }));
  $("login").close();
  $("logout").hidden = false;
  link.start(token, role, name);
}

$("login-form").addEventListener("submit", (e) => {
  e.preventDefault();
  const token = $("token").value.trim();
  if (!token) return;
  login(token, $("login-role").value, $("client-name").value.trim());
  $("token").value = "";
});

setRole(null);
setLink("down", "not logged in");
{
  // #token=...&role=...: split by hand, as URLSearchParams would turn a base64 token's "+"
  // into a space
  const hash = new Map();
  for (const part of location.hash.slice(1).split("&")) {
    const eq = part.indexOf("=");
    if (eq <= 0) continue;
    try { hash.set(part.slice(0, eq), decodeURIComponent(part.slice(eq + 1))); } catch { /* bad escape: ignored */ }
  }
  const fromHash = hash.has("token") ? hash.get("token") : null;
  if (fromHash !== null) {
    // the fragment never reached the server; take it out of the address bar and history
    history.replaceState(null, "", location.pathname + location.search);
    $("token").value = fromHash;
    if (hash.get("role")) $("login-role").value = hash.get("role") === "observer" ? "observer" : "operator";
    showLogin("");
  } else {
    let saved = null;
    try { saved = JSON.parse(sessionStorage.getItem(TOKEN_KEY) || "null"); } catch { saved = null; }
    if (saved && saved.token) login(saved.token, saved.role || "operator", saved.name || "");
    else showLogin("");
  }
}
