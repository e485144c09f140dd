// bioimp operator dashboard: live per-joint plots from the telemetry WebSocket, services,
// e-stop, gains (with presets and per-field validation errors), limits and the audit log,
// for any robot the supervisor knows: its joints (count and names) come from its description.
// Plots are uPlot, vendored in static/vendor/: the page must work with no internet access.
"use strict";

const API = "/api/v1";
let JOINTS = []; // the chosen robot's joint labels, from its description
const CAPACITY = 600; // samples kept per joint: 12 s at the 50 Hz stream rate
const WINDOW_S = 10; // seconds shown
const SCALARS = [["pi", "π"], ["delta", "δ (s)"], ["a", "a"], ["b", "b (1/rad)"]];
const VECTORS = [
  ["alpha", "α"], ["beta", "β"], ["eta", "η"], ["k_min", "K min"], ["k_max", "K max"],
  ["q_desired", "q₀ (rad)"], ["qd_desired", "q̇₀ (rad/s)"],
];
const COLORS = {};

// Exposed for the browser test and for curious operators (window.bioimpDashboard in devtools).
const state = {
  robot: null,
  description: null,
  labels: JOINTS,
  revision: null,
  gains: null,
  samples: 0,
  frames: 0,
  last: null,
  shown: null, // the frame the readouts show (they update at READOUT_HZ, frames come faster)
  plotted: null, // the frame the plots end with (they redraw at PLOT_HZ)
  services: {},
  estopEngaged: null,
  streamOpen: false,
};
window.bioimpDashboard = state;

const $ = (id) => document.getElementById(id);

// --- HTTP ----------------------------------------------------------------------------------

function token() {
  return localStorage.getItem("bioimp.token") || "";
}

// A 401 (no token, where one is needed) asks for one, once for all the requests that got it at
// the same time; after a cancel it does not ask again until the token field changes.
let asking = null;
let declined = false;

function askToken(detail) {
  if (declined) return Promise.resolve(false);
  if (!asking) {
    asking = new Promise((resolve) => {
      const given = window.prompt(`${detail || "This needs a token."} Token:`, "");
      const value = (given || "").trim();
      if (value) {
        localStorage.setItem("bioimp.token", value);
        $("token").value = value;
      } else {
        declined = true;
        say("No token given: reads and writes that need one are refused.", "error");
      }
      setTimeout(() => { asking = null; }, 0);
      resolve(Boolean(value));
    });
  }
  return asking;
}

async function api(method, path, body, extraHeaders, retried) {
  const headers = { Accept: "application/json", ...(extraHeaders || {}) };
  const t = token();
  if (t) headers.Authorization = "Bearer " + t;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let res;
  try {
    res = await fetch(API + path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (err) {
    return { ok: false, status: 0, data: { error: "network", detail: String(err) } };
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch (_) { data = { detail: text }; }
  }
  if (res.status === 401 && !retried && (await askToken(data && data.detail))) {
    return api(method, path, body, extraHeaders, true);
  }
  return { ok: res.ok, status: res.status, data, etag: res.headers.get("ETag") };
}

// Short labels from the joint names: what all of them share at the start and end (between
// "_") is dropped, "left_s0".."left_w2" -> S0..W2, "shoulder_pan_joint" -> shoulder_pan.
function jointLabels(names) {
  const parts = names.map((n) => n.split("_"));
  const shared = (pick) => {
    let k = 0;
    while (parts.every((p) => p.length > k + 1 && pick(p, k) === pick(parts[0], k))) k += 1;
    return k;
  };
  const head = names.length > 1 ? shared((p, k) => p[k]) : 0;
  const tail = names.length > 1 ? shared((p, k) => p[p.length - 1 - k]) : 0;
  const labels = parts.map((p) => p.slice(head, p.length - tail).join("_"));
  if (new Set(labels).size !== labels.length || labels.some((l) => !l)) return names;
  return labels.map((l) => (l.length <= 3 ? l.toUpperCase() : l));
}

function robotPath(rest) {
  return `/robots/${encodeURIComponent(state.robot)}/${rest}`;
}

// Every action on one robot: none is sent before the page has chosen one (it would go out as
// /robots/null/... and come back 404).
function robotChosen(what) {
  if (state.robot) return true;
  say(`${what}: no robot chosen yet (the selector above; E-STOP ALL needs none).`, "error");
  return false;
}

function say(text, kind) {
  const box = $("message");
  box.textContent = text;
  box.className = "message " + (kind || "");
  box.hidden = false;
  clearTimeout(say.timer);
  say.timer = setTimeout(() => { box.hidden = true; }, kind === "error" ? 12000 : 5000);
}

function describe(result) {
  const d = result.data || {};
  let text = `${result.status} ${d.error || ""}: ${d.detail || ""}`;
  const sides = Object.entries(d.sides || {}).map(([s, v]) => `${s}: ${v}`);
  if (sides.length) text += ` (${sides.join("; ")})`;
  return text;
}

// --- plots ---------------------------------------------------------------------------------

// Each joint: three uPlot strips over one time axis, on plain arrays uPlot keeps by reference;
// a redraw appends the frames since the last one and drops what is past CAPACITY.
const STRIPS = [
  { keys: ["q0", "q"], label: "rad", minSpan: 0.02, dashed: { q0: true } },
  { keys: ["u", "tau"], label: "Nm", minSpan: 0.5, dashed: {} },
  { keys: ["k"], label: "Nm/rad", minSpan: 1, dashed: {} },
];
const STRIP_HEIGHT_PX = 70;
const KEYS = ["q", "q0", "tau", "u", "k"];

let traces = []; // traces[joint]: the plotted samples
const plots = []; // plots[joint][strip]: the uPlot instances, for the browser test too
state.plots = plots;
state.capacity = CAPACITY;
let readouts = [];
const pending = []; // [arrival s, frame] since the last redraw
let plotNow = 0; // the right edge of every plot's window, in seconds

// At least minSpan tall (a still joint is a flat line, not amplified noise), padded by 8 %.
function yRange(minSpan) {
  return (u, lo, hi) => {
    if (lo == null || hi == null || !isFinite(lo)) { lo = -minSpan / 2; hi = minSpan / 2; }
    if (hi - lo < minSpan) {
      const mid = (hi + lo) / 2;
      lo = mid - minSpan / 2;
      hi = mid + minSpan / 2;
    }
    const pad = (hi - lo) * 0.08;
    return [lo - pad, hi + pad];
  };
}

function makeStrip(strip, h, target, width) {
  const opts = {
    width,
    height: STRIP_HEIGHT_PX,
    legend: { show: false },
    cursor: { show: false }, // no hover work: the renderer stays free for the operator's clicks
    scales: {
      x: { time: false, range: () => [plotNow - WINDOW_S, plotNow] },
      y: { range: yRange(strip.minSpan) },
    },
    axes: [
      { show: false },
      {
        label: strip.label, labelSize: 14, labelFont: "10px system-ui, sans-serif",
        font: "10px system-ui, sans-serif", size: 40, space: 18, stroke: "#6b7480",
        grid: { stroke: "#e3e6ea", width: 1 }, ticks: { show: false },
      },
    ],
    series: [{}, ...strip.keys.map((k) => ({
      stroke: COLORS[k], width: 1.5, dash: strip.dashed[k] ? [5, 4] : undefined,
    }))],
  };
  return new uPlot(opts, [h.t, ...strip.keys.map((k) => h[k])], target);
}

// The joint cards for the chosen robot's JOINTS (old plots, history and frames dropped).
function buildJoints() {
  const style = getComputedStyle(document.documentElement);
  for (const k of KEYS) COLORS[k] = style.getPropertyValue("--" + k).trim();
  const grid = $("joint-grid");
  for (const strips of plots) for (const u of strips) u.destroy();
  plots.length = 0;
  pending.length = 0;
  readouts = [];
  grid.innerHTML = "";
  traces = JOINTS.map(() => {
    const h = { t: [] };
    for (const k of KEYS) h[k] = [];
    return h;
  });
  JOINTS.forEach((label, j) => {
    const card = document.createElement("div");
    card.className = "joint";
    card.innerHTML = `
      <h3><span>${label}</span><span class="name" data-role="name"></span></h3>
      <div class="readout">
        <div><span>q </span><b data-role="q">–</b></div>
        <div><span>q₀ </span><b data-role="q0">–</b></div>
        <div><span>τ </span><b data-role="tau">–</b></div>
        <div><span>K </span><b data-role="k">–</b></div>
        <div><span>u </span><b data-role="u">–</b></div>
      </div>
      <div class="plots" data-joint="${j}" aria-label="joint ${label} plots"></div>`;
    grid.appendChild(card);
    const box = card.querySelector(".plots");
    plots.push(STRIPS.map((strip) => makeStrip(strip, traces[j], box, box.clientWidth)));
    const r = {};
    card.querySelectorAll("[data-role]").forEach((el) => { r[el.dataset.role] = el; });
    readouts.push(r);
  });
}

function followResizes() {
  const grid = $("joint-grid");
  new ResizeObserver(() => {
    plots.forEach((strips, j) => {
      const width = grid.children[j].querySelector(".plots").clientWidth;
      for (const u of strips) if (u.width !== width) u.setSize({ width, height: STRIP_HEIGHT_PX });
    });
  }).observe(grid);
}

function fmt(x, digits) {
  if (x === undefined || x === null || !isFinite(x)) return "–";
  const text = Number(x).toFixed(digits);
  return Number(text) === 0 ? Number(0).toFixed(digits) : text; // no "-0.000"
}

function onFrame(frame) {
  if (!frame.joint_state || !frame.adaptation) return;
  state.frames += 1;
  state.last = frame;
  // Taken into the plots at their next redraw, so what uPlot holds is what it drew.
  if (pending.length >= CAPACITY) pending.shift(); // a hidden tab draws nothing
  pending.push([performance.now() / 1000, frame]);
  state.samples += 1;
}

function takePending() {
  for (const [t, frame] of pending) {
    const js = frame.joint_state;
    const ad = frame.adaptation;
    for (let j = 0; j < JOINTS.length; j++) {
      const h = traces[j];
      h.t.push(t);
      h.q.push(js.position[j]);
      h.q0.push(ad.q_desired[j]);
      h.tau.push(ad.torque[j]);
      h.u.push(ad.feedforward[j]);
      h.k.push(ad.stiffness[j]);
    }
  }
  state.plotted = pending[pending.length - 1][1];
  pending.length = 0;
  for (const h of traces) {
    const excess = h.t.length - CAPACITY;
    if (excess > 0) for (const key in h) h[key].splice(0, excess);
  }
}

function updateReadouts() {
  const frame = state.last;
  if (!frame) return;
  state.shown = frame;
  const js = frame.joint_state;
  const ad = frame.adaptation;
  for (let j = 0; j < JOINTS.length; j++) {
    const r = readouts[j];
    r.name.textContent = js.name[j];
    r.q.textContent = fmt(js.position[j], 3);
    r.q0.textContent = fmt(ad.q_desired[j], 3);
    r.tau.textContent = fmt(ad.torque[j], 2);
    r.k.textContent = fmt(ad.stiffness[j], 1);
    r.u.textContent = fmt(ad.feedforward[j], 2);
  }
  const tank = $("tank");
  const level = ad.tank_level_j;
  tank.dataset.level = level === null || level === undefined ? "" : String(level);
  tank.textContent = tank.dataset.level === "" ? "energy tank: off" :
    `energy tank: ${fmt(level, 3)} J (in ${fmt(ad.tank_inflow_j * 1000, 3)} / out ` +
    `${fmt(ad.tank_outflow_j * 1000, 3)} mJ per tick)`;
}

// Plots redraw at most PLOT_HZ and the numbers at READOUT_HZ: the stream brings 50 frames/s,
// and redrawing or relaying out on each would keep a slow machine's renderer busy enough
// to delay the operator's clicks (the e-stop button among them).
const PLOT_HZ = 20;
const READOUT_HZ = 4;
let lastPlot = 0;
let lastReadout = 0;

function draw(frameMs) {
  requestAnimationFrame(draw);
  if (frameMs - lastReadout >= 1000 / READOUT_HZ) {
    lastReadout = frameMs;
    updateReadouts();
  }
  if (!pending.length || frameMs - lastPlot < 1000 / PLOT_HZ) return;
  lastPlot = frameMs;
  takePending();
  plotNow = performance.now() / 1000;
  plots.forEach((strips, j) => {
    const h = traces[j];
    strips.forEach((u, s) => u.setData([h.t, ...STRIPS[s].keys.map((k) => h[k])]));
  });
}

// --- telemetry stream ----------------------------------------------------------------------

let socket = null;
let framesThisSecond = 0;

function closeStream() {
  const ws = socket;
  socket = null; // its onclose then does not reconnect, nor its late frames reach the plots
  if (ws) ws.close();
  state.streamOpen = false;
}

function connectStream() {
  if (!state.robot || socket) return;
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const t = token();
  const query = "max_hz=50" + (t ? "&token=" + encodeURIComponent(t) : "");
  const url = `${scheme}://${location.host}${API}/robots/${encodeURIComponent(state.robot)}/telemetry/stream?${query}`;
  const ws = new WebSocket(url);
  socket = ws;
  ws.onopen = () => { state.streamOpen = true; };
  ws.onmessage = (event) => {
    if (socket !== ws) return;
    framesThisSecond += 1;
    onFrame(JSON.parse(event.data));
  };
  ws.onclose = () => {
    state.streamOpen = false;
    if (socket === ws) {
      socket = null;
      setTimeout(connectStream, 1000);
    }
  };
}

let rateSince = performance.now();
setInterval(() => {
  const now = performance.now();
  const rate = (framesThisSecond * 1000) / (now - rateSince);
  $("stream-info").textContent = state.streamOpen
    ? `stream: ${rate.toFixed(0)} frames/s`
    : "stream: reconnecting…";
  framesThisSecond = 0;
  rateSince = now;
}, 1000);

// --- status, services, e-stop ----------------------------------------------------------------

function renderServices(services) {
  const box = $("services");
  box.innerHTML = "";
  for (const [name, alive] of Object.entries(services)) {
    const pill = document.createElement("span");
    pill.className = "pill" + (alive ? " alive" : "");
    pill.dataset.service = name;
    pill.dataset.alive = String(alive);
    pill.textContent = name;
    box.appendChild(pill);
  }
}

function renderFigures(status) {
  const parts = [];
  const c = status.controller;
  const r = status.robot_side;
  if (c) {
    parts.push(`controller ${c.lifecycle} · ${Math.round(c.tick_rate_hz)} Hz · ` +
      `latency p99 ${Math.round(c.latency.p99_us)} µs · gains r${c.gains_revision}` +
      (c.gains_settling ? " (settling)" : "") +
      (c.tank_depleted ? " · ENERGY TANK DEPLETED" : "") +
      (c.tank_depletions ? ` · tank depletions ${c.tank_depletions}` : ""));
    $("tank").dataset.depleted = String(Boolean(c.tank_depleted));
  }
  if (r) {
    let rt = `robot ${r.backend} ${r.mode}`;
    if (r.real_time_factor !== null && r.real_time_factor !== undefined) rt += ` · RTF ${r.real_time_factor.toFixed(2)}`;
    // The loop as the robot side sees it over the last second: fresh commands, and state
    // published -> its command received on the robot side's own clock.
    if (r.answered_pct !== null && r.answered_pct !== undefined) rt += ` · ${r.answered_pct.toFixed(1)} % answered`;
    if (r.command_latency && r.command_latency.count) {
      rt += ` · state→command p50 ${Math.round(r.command_latency.p50_us)} / p99 ${Math.round(r.command_latency.p99_us)} µs`;
    }
    parts.push(rt);
  }
  $("figures").textContent = parts.join("  |  ") || "no status yet";
}

function renderEstop(status) {
  const sides = [];
  if (status.estop.engaged) sides.push("supervisor");
  if (status.controller && status.controller.estop_engaged) sides.push("controller");
  if (status.robot_side && status.robot_side.estop_engaged) sides.push("robot");
  const engaged = sides.length > 0;
  state.estopEngaged = engaged;
  const box = $("estop-state");
  box.dataset.engaged = String(engaged);
  box.textContent = engaged ? "E-STOP ENGAGED" : "running";
  box.title = engaged ? `latched at: ${sides.join(", ")}. ${status.estop.reason || ""}` : "";
}

async function pollStatus() {
  const robot = state.robot;
  if (!robot) return;
  if (!state.description) await loadDescription();
  const res = await api("GET", robotPath("status"));
  if (!res.ok || robot !== state.robot) return; // an answer about the robot left behind
  const wasAlive = state.services.controller;
  state.services = res.data.services;
  renderServices(res.data.services);
  renderFigures(res.data);
  renderEstop(res.data);
  if (res.data.services.controller && (!wasAlive || state.revision === null)) loadGains();
  if (res.data.gains_revision !== null && state.revision !== null &&
      res.data.controller && res.data.controller.gains_revision !== state.revision &&
      !formTouched) {
    loadGains();
  }
}

async function engageEstop() {
  if (!robotChosen("E-stop")) return;
  const res = await api("POST", robotPath("estop"), { reason: "e-stop button on the dashboard" });
  if (res.ok) { say(`E-stop of ${state.robot} engaged.`, "ok"); pollStatus(); } else say("E-stop: " + describe(res), "error");
}

async function engageEstopAll() {
  const res = await api("POST", "/estop", { reason: "e-stop all button on the dashboard" });
  if (!res.ok) { say("E-stop all: " + describe(res), "error"); return; }
  const robots = Object.entries(res.data.robots);
  const silent = robots.filter(([, r]) => !r.acknowledged).map(([name, r]) =>
    `${name} (${Object.entries(r.sides).map(([s, v]) => `${s}: ${v}`).join(", ")})`);
  say(`E-stop engaged on ${robots.length} robot(s)` +
    (silent.length ? `; not acknowledged by: ${silent.join("; ")}` : "; all acknowledged."),
    silent.length ? "error" : "ok");
  pollStatus();
  pollAudit();
}

async function resetEstop() {
  if (!robotChosen("E-stop reset")) return;
  const res = await api("POST", robotPath("estop/reset"),
    { reason: "reset from the dashboard" });
  if (res.ok) say("E-stop reset: controller re-arms from K=0, u=0.", "ok");
  else say("Reset refused: " + describe(res), "error");
  pollStatus();
  pollAudit();
}

// --- gains ---------------------------------------------------------------------------------

let formTouched = false;

function buildGainsForm() {
  const scalars = $("gains-scalars");
  scalars.innerHTML = "";
  for (const [name, label] of SCALARS) {
    const wrap = document.createElement("label");
    wrap.innerHTML = `${label}<input class="num" data-field="${name}" inputmode="decimal">` +
      `<div class="field-error" data-error-for="${name}"></div>`;
    scalars.appendChild(wrap);
  }
  $("gains-head").innerHTML = "<tr><th></th>" + JOINTS.map((j) => `<th>${j}</th>`).join("") + "</tr>";
  const body = $("gains-vectors");
  body.innerHTML = "";
  for (const [name, label] of VECTORS) {
    const row = document.createElement("tr");
    row.innerHTML = `<th>${label}</th>` + JOINTS.map((_, j) =>
      `<td><input class="num" data-field="${name}" data-index="${j}" inputmode="decimal"></td>`).join("");
    body.appendChild(row);
    const err = document.createElement("tr");
    err.className = "error-row";
    err.innerHTML = `<td colspan="${JOINTS.length + 1}" class="field-error" data-error-for="${name}"></td>`;
    body.appendChild(err);
  }
  formTouched = false;
  $("gains-rev").textContent = "revision ?";
}

function watchGainsForm() {
  $("gains-form").addEventListener("input", () => { formTouched = true; });
  $("gains-form").addEventListener("submit", (event) => { event.preventDefault(); applyGains(); });
  $("gains-reload").addEventListener("click", () => loadGains());
}

function fillGains(gains) {
  formTouched = false;
  for (const input of document.querySelectorAll("#gains-form input[data-field]")) {
    const v = gains[input.dataset.field];
    const value = input.dataset.index === undefined ? v : (v === null ? null : v[Number(input.dataset.index)]);
    input.value = value === null || value === undefined ? "" : String(Number(value.toPrecision(6)));
    input.placeholder = value === null ? "latch" : "";
  }
  clearErrors();
}

function numberOrRaw(text) {
  const trimmed = text.trim();
  const n = Number(trimmed);
  return trimmed !== "" && isFinite(n) ? n : trimmed; // the server names what is wrong
}

function readGains() {
  // What the form does not show (smoothing, the energy tank) is kept as loaded.
  const out = state.gains ? { smoothing_s: state.gains.smoothing_s, tank: state.gains.tank } : {};
  for (const [name] of SCALARS) {
    out[name] = numberOrRaw(document.querySelector(`input[data-field="${name}"]`).value);
  }
  for (const [name] of VECTORS) {
    const inputs = [...document.querySelectorAll(`input[data-field="${name}"][data-index]`)];
    if (name === "q_desired" && inputs.every((i) => i.value.trim() === "")) {
      out[name] = null;
    } else {
      out[name] = inputs.map((i) => numberOrRaw(i.value));
    }
  }
  return out;
}

function clearErrors() {
  document.querySelectorAll("[data-error-for]").forEach((el) => { el.textContent = ""; });
  document.querySelectorAll("input.invalid").forEach((el) => el.classList.remove("invalid"));
}

function showErrors(fields) {
  clearErrors();
  for (const f of fields) {
    const [name, index] = f.field.split(".");
    const slot = document.querySelector(`[data-error-for="${name}"]`) ||
      document.querySelector('[data-error-for="(body)"]');
    slot.textContent = slot.textContent ? slot.textContent + "; " + f.message : f.message;
    const selector = index === undefined
      ? `input[data-field="${name}"]`
      : `input[data-field="${name}"][data-index="${index}"]`;
    document.querySelectorAll(selector).forEach((el) => el.classList.add("invalid"));
  }
}

async function loadGains() {
  const robot = state.robot;
  if (!robot || !state.services.controller || !state.description) return;
  const res = await api("GET", robotPath("gains"));
  if (!res.ok || robot !== state.robot) return;
  state.revision = res.data.revision;
  state.gains = res.data;
  $("gains-rev").textContent = `revision ${res.data.revision}`;
  fillGains(res.data);
}

function reportGainsWrite(res, what) {
  if (res.ok) {
    state.revision = res.data.revision;
    state.gains = res.data.gains;
    $("gains-rev").textContent = `revision ${res.data.revision}`;
    fillGains(res.data.gains);
    const seq = res.data.applied_at_state_seq;
    say(`${what}: controller acknowledged revision ${res.data.revision}` +
      (seq === null ? "." : ` from state ${seq}.`), "ok");
  } else if (res.status === 422) {
    showErrors(res.data.fields || []);
    say(`${what} refused: fix the fields marked in red.`, "error");
  } else if (res.status === 409) {
    say(`${what} refused: ${res.data.detail}. Reloaded the current gains.`, "error");
    loadGains();
  } else {
    say(`${what}: ${describe(res)}`, "error");
  }
  pollAudit();
}

async function applyGains() {
  if (!robotChosen("Gains")) return;
  const headers = state.revision === null ? {} : { "If-Match": `"${state.revision}"` };
  const res = await api("PUT", robotPath("gains"), readGains(), headers);
  reportGainsWrite(res, "Gains");
}

async function applyPreset(name) {
  if (!robotChosen(`Preset ${name}`)) return;
  const res = await api("POST", robotPath(`gains/preset/${encodeURIComponent(name)}`));
  reportGainsWrite(res, `Preset ${name}`);
}

async function loadPresets() {
  const res = await api("GET", "/presets");
  if (!res.ok) return;
  const box = $("presets");
  box.innerHTML = "";
  for (const name of Object.keys(res.data)) {
    const button = document.createElement("button");
    button.type = "button";
    button.dataset.preset = name;
    button.textContent = `apply ${name}`;
    button.addEventListener("click", () => applyPreset(name));
    box.appendChild(button);
  }
}

// --- limits and audit ----------------------------------------------------------------------

async function pollLimits() {
  const robot = state.robot;
  if (!robot) return;
  const res = await api("GET", robotPath("limits"));
  if (!res.ok || robot !== state.robot) return;
  const view = res.data;
  const shown = view.sides.controller || view.sides.robot || view.accepted;
  const revs = ["controller", "robot"].map((s) => `${s} ${view.sides[s] ? "r" + view.sides[s].revision : "—"}`);
  $("limits-rev").textContent = revs.join(" · ") + (view.consistent ? "" : " (not consistent)");
  const table = $("limits-table");
  if (!shown) { table.innerHTML = "<tr><td class='muted'>no side answered</td></tr>"; return; }
  const rows = [["effort_max", "τ max (Nm)", 0], ["position_min", "q min (rad)", 2],
    ["position_max", "q max (rad)", 2], ["velocity_max", "q̇ max (rad/s)", 1]];
  table.innerHTML = "<thead><tr><th></th>" + JOINTS.map((j) => `<th>${j}</th>`).join("") + "</tr></thead>" +
    rows.map(([k, label, d]) => `<tr><th>${label}</th>` +
      shown[k].map((v) => `<td>${fmt(v, d)}</td>`).join("") + "</tr>").join("");
  $("limits-extra").textContent =
    `command timeout ${shown.command_timeout_s * 1000} ms · state timeout ${shown.state_timeout_s * 1000} ms`;
}

async function pollAudit() {
  const res = await api("GET", "/audit?limit=12");
  if (!res.ok) return;
  const list = $("audit");
  list.innerHTML = "";
  for (const e of res.data) {
    const li = document.createElement("li");
    const parts = [
      ["muted", new Date(e.at).toLocaleTimeString()],
      ["who", e.who],
      ["muted", e.robot],
      ["", e.action],
      ["res-" + e.result, e.result],
      ["muted", e.detail],
    ];
    for (const [cls, text] of parts) {
      const span = document.createElement("span");
      span.className = cls;
      span.textContent = text + " ";
      li.appendChild(span);
    }
    list.appendChild(li);
  }
}

// --- robots ------------------------------------------------------------------------------

// The chosen robot's description: its joints size the plots, the gains form and the limits.
let describing = null; // [robot, the request on its way]: one at a time

function loadDescription() {
  if (!describing || describing[0] !== state.robot) {
    const asked = [state.robot, describeRobot()];
    describing = asked;
    asked[1].finally(() => { if (describing === asked) describing = null; });
  }
  return describing[1];
}

async function describeRobot() {
  const robot = state.robot;
  const res = await api("GET", robotPath("description"));
  if (robot !== state.robot || state.description) return;
  if (!res.ok) {
    $("stream-info").textContent = `no description of ${robot} yet: ${describe(res)}`;
    return;
  }
  state.description = res.data;
  JOINTS = jointLabels(res.data.joint_names);
  state.labels = JOINTS;
  buildJoints();
  buildGainsForm();
  connectStream();
  pollLimits();
  loadGains();
}

async function listRobots() {
  const res = await api("GET", "/robots");
  if (res.status === 401 || res.status === 403) {
    say(`This supervisor needs a valid token for reads too: ${describe(res)}`, "error");
  }
  if (!res.ok) return [];
  const select = $("robot");
  const names = res.data.map((r) => r.robot);
  const shown = [...select.options].map((o) => o.value);
  if (names.join() !== shown.join()) {
    select.innerHTML = "";
    for (const name of names) select.add(new Option(name, name));
    if (state.robot) select.value = state.robot;
  }
  return res.data;
}

// Switch: the stream, plots, gains and limits all start again for the robot chosen, which is
// kept in the URL (?robot=) and in localStorage, so a reload or a new tab shows it again.
async function switchRobot(robot) {
  if (robot === state.robot) return;
  closeStream();
  Object.assign(state, {
    robot, description: null, revision: null, gains: null, last: null, shown: null,
    plotted: null, services: {}, estopEngaged: null,
  });
  JOINTS = [];
  state.labels = JOINTS;
  buildJoints();
  buildGainsForm();
  $("limits-table").innerHTML = "";
  $("robot").value = robot;
  localStorage.setItem("bioimp.robot", robot);
  const url = new URL(location.href);
  url.searchParams.set("robot", robot);
  window.history.replaceState(null, "", url);
  await pollStatus();
}

async function chooseRobot() {
  const robots = await listRobots();
  const names = robots.map((r) => r.robot);
  const wanted = [new URLSearchParams(location.search).get("robot"),
    localStorage.getItem("bioimp.robot")].find((r) => r && names.includes(r));
  const withController = robots.find((r) => r.services.controller);
  const robot = wanted || (withController && withController.robot) || names[0];
  if (robot) await switchRobot(robot);
  $("robot").addEventListener("change", (event) => switchRobot(event.target.value));
}

// Poll again only after the previous answer: a slow supervisor gets one request at a time.
function every(ms, poll) {
  const run = async () => {
    try { await poll(); } finally { setTimeout(run, ms); }
  };
  setTimeout(run, ms);
}

async function start() {
  followResizes();
  watchGainsForm();
  const tokenInput = $("token");
  tokenInput.value = token();
  tokenInput.addEventListener("change", () => {
    declined = false;
    localStorage.setItem("bioimp.token", tokenInput.value.trim());
    location.reload(); // reads, the stream and writes all start again with the new token
  });
  $("estop").addEventListener("click", engageEstop);
  $("estop-all").addEventListener("click", engageEstopAll);
  $("estop-reset").addEventListener("click", resetEstop);
  await loadPresets();
  await chooseRobot();
  pollAudit();
  every(1000, pollStatus);
  every(3000, pollLimits);
  every(3000, pollAudit);
  every(3000, listRobots);
  requestAnimationFrame(draw);
}

start();
