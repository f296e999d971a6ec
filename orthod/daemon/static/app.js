// The operator's page of orthod serve (docs/reference.md §10). Plain browser JavaScript:
// no build step, no library, nothing fetched from anywhere but this daemon.
// Plots are SVG drawn here: a few gauges, projections and polar plots need no
// plotting library, and SVG keeps them sharp at any zoom and readable by tests.
//
// Every call goes through api()/stream(), which add `Authorization: Bearer`
// when the daemon has a token. The token is asked for once (on the first 401)
// and kept in sessionStorage: this tab only, gone when it closes. Server-sent
// events are read with fetch() streaming, not EventSource, because
// EventSource cannot send the header and the token must never be in a URL.
"use strict";

const TOKEN_KEY = "orthod.token";
const COLORS = ["#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9"];
const SVGNS = "http://www.w3.org/2000/svg";
const LIVE_HZ = 5;
const STALE_MS = 3000;

const state = {
  bench: null,
  lastReading: null,
  lastReadingAt: 0,
  arrivals: [],
  status: null,
  run: null, // {id, state, done, total, trajectory}
  runStream: null,
  points: new Map(), // "traj\u0000index" -> {trajectory, index, s}
  trajOrder: [],
  estimate: null,
  estimateBusy: false,
  estimateAgain: false,
  estimateAt: 0,
  campaign: null, // {label, body, type}
  checkOk: false,
  moving: false,
  history: [],
};

const $ = (id) => document.getElementById(id);

// -- calls ---------------------------------------------------------------------
let tokenPrompt = null;

function token() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

function askToken(why) {
  if (tokenPrompt) return tokenPrompt;
  tokenPrompt = new Promise((resolve) => {
    const dlg = $("token-dialog");
    $("token-why").textContent = (why ? why + " " : "") + "It is kept for this tab only.";
    $("token-input").value = "";
    const form = $("token-form");
    const done = (ev) => {
      ev.preventDefault();
      const value = $("token-input").value.trim();
      if (!value) return;
      sessionStorage.setItem(TOKEN_KEY, value);
      form.removeEventListener("submit", done);
      dlg.close();
      tokenPrompt = null;
      resolve(value);
    };
    form.addEventListener("submit", done);
    dlg.showModal();
    $("token-input").focus();
  });
  return tokenPrompt;
}

function headers(extra) {
  const h = Object.assign({ Accept: "application/json" }, extra || {});
  const t = token();
  if (t) h.Authorization = "Bearer " + t;
  return h;
}

async function authorised(doFetch) {
  // one retry per new token: a wrong one is asked for again
  for (;;) {
    const resp = await doFetch();
    if (resp.status !== 401) return resp;
    await askToken(token() ? "That token was refused." : "");
  }
}

async function api(method, path, body, type) {
  const opts = { method, cache: "no-store", credentials: "same-origin" };
  const extra = {};
  if (body !== undefined) {
    opts.body = typeof body === "string" ? body : JSON.stringify(body);
    extra["Content-Type"] = type || "application/json";
  } else if (method !== "GET") {
    extra["Content-Type"] = "application/json";
  }
  const resp = await authorised(() => fetch(path, Object.assign({ headers: headers(extra) }, opts)));
  const text = await resp.text();
  let doc = text;
  try { doc = JSON.parse(text); } catch (e) { /* not JSON */ }
  return { status: resp.status, doc, text };
}

function errorText(doc) {
  if (doc && typeof doc === "object") {
    const d = doc.detail !== undefined ? doc.detail : doc;
    if (Array.isArray(d)) return d.map((x) => (x.loc || []).join(".") + ": " + x.msg).join("; ");
    return String(d);
  }
  return String(doc);
}

// Server-sent events over fetch: calls onEvent(type, data) until the stream
// ends or `signal` aborts. Returns normally when the server closes it.
async function stream(path, onEvent, signal) {
  const resp = await authorised(() => fetch(path, {
    headers: headers({ Accept: "text/event-stream" }), cache: "no-store", signal,
  }));
  if (!resp.ok) throw new Error(path + ": HTTP " + resp.status + " " + errorText(await resp.text()));
  const reader = resp.body.getReader();
  const decoder = new TextDecoder();
  let buf = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buf += decoder.decode(value, { stream: true });
    let cut;
    while ((cut = buf.indexOf("\n\n")) >= 0) {
      const block = buf.slice(0, cut);
      buf = buf.slice(cut + 2);
      let type = "message";
      const data = [];
      for (const line of block.split("\n")) {
        if (line.startsWith(":")) continue;
        if (line.startsWith("event:")) type = line.slice(6).trim();
        else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
      }
      if (!data.length) continue;
      let doc = data.join("\n");
      try { doc = JSON.parse(doc); } catch (e) { /* keep text */ }
      onEvent(type, doc);
    }
  }
}

function say(text, isError) {
  const el = $("message");
  el.textContent = text;
  el.hidden = !text;
  el.classList.toggle("error", !!isError);
}

// -- formatting ------------------------------------------------------------------
function mm(v, digits) {
  if (v === null || v === undefined || !Number.isFinite(v)) return "—";
  const s = v.toFixed(digits === undefined ? 4 : digits);
  return (v >= 0 ? "+" : "") + s; // ASCII minus: the number parses as it reads
}

function svg(tag, attrs, parent) {
  const el = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, v);
  if (parent) parent.appendChild(el);
  return el;
}

function el(tag, attrs, text, parent) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined && text !== null) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}

function color(traj) {
  let i = state.trajOrder.indexOf(traj);
  if (i < 0) { state.trajOrder.push(traj); i = state.trajOrder.length - 1; }
  return COLORS[i % COLORS.length];
}

// -- commissioning: gauges ---------------------------------------------------------
function buildGauges() {
  const box = $("sensors");
  box.textContent = "";
  const sensors = (state.bench && state.bench.sensors) || {};
  for (const [name, r] of Object.entries(sensors)) {
    const card = el("div", { class: "sensor", id: "sensor-" + name, "data-state": "unknown" }, null, box);
    const head = el("div", { class: "sensor-head" }, null, card);
    el("span", { class: "sensor-name", "aria-hidden": "true" }, "Sensor " + name.toUpperCase(), head);
    el("span", {
      class: "sensor-value", role: "meter", "aria-label": "sensor " + name,
      "aria-valuemin": String(r.min_mm), "aria-valuemax": String(r.max_mm),
      "aria-valuetext": "no reading",
    }, "—", head);
    const g = svg("svg", { viewBox: "0 0 300 40", class: "gauge", "aria-hidden": "true", focusable: "false" }, card);
    svg("rect", { x: 10, y: 12, width: 280, height: 16, rx: 3, class: "gauge-track" }, g);
    svg("rect", { x: 150 - 28, y: 12, width: 56, height: 16, class: "gauge-good" }, g);
    svg("line", { x1: 150, x2: 150, y1: 6, y2: 34, class: "gauge-target" }, g);
    svg("path", { d: "M0,0 l-6,-9 h12 z", class: "gauge-marker", transform: "translate(150,12)", visibility: "hidden" }, g);
    el("div", { class: "sensor-range", "aria-hidden": "true" },
      `${mm(r.min_mm, 1)} … target ${mm(r.target_mm, 2)} … ${mm(r.max_mm, 1)} mm`, card);
    el("div", { class: "sensor-alarm", "aria-hidden": "true" }, "OUT OF RANGE", card);
  }
}

function showSensor(name, value) {
  const card = $("sensor-" + name);
  if (!card || !state.bench.sensors[name]) return;
  const r = state.bench.sensors[name];
  const meter = card.querySelector("[role=meter]");
  const marker = card.querySelector(".gauge-marker");
  if (value === null || value === undefined) {
    card.dataset.state = "out-of-range";
    meter.textContent = "out of range";
    meter.setAttribute("aria-valuetext", "out of range");
    meter.removeAttribute("aria-valuenow");
    marker.setAttribute("visibility", "hidden");
    return;
  }
  const span = r.max_mm - r.min_mm;
  const frac = (value - r.min_mm) / span;
  const off = Math.abs(value - r.target_mm) / (span / 2);
  const b = state.bench; // thresholds from the daemon (orthod.campaign.live), one rule for page and terminal
  card.dataset.state = off > 1 ? "out-of-range" : off > b.near_limit_fraction ? "near-limit"
    : off < b.centred_fraction ? "centred" : "in-range";
  meter.textContent = mm(value) + " mm";
  meter.setAttribute("aria-valuenow", String(value));
  meter.setAttribute("aria-valuetext", mm(value) + " mm" + (card.dataset.state === "near-limit" ? ", near the limit" : ""));
  const x = 10 + 280 * Math.min(Math.max(frac, 0), 1);
  marker.setAttribute("transform", `translate(${x.toFixed(1)},12)`);
  marker.setAttribute("visibility", "visible");
}

function showReading(doc, source) {
  state.lastReading = doc;
  state.lastReadingAt = Date.now();
  const now = performance.now();
  state.arrivals.push(now);
  while (state.arrivals.length && now - state.arrivals[0] > 3000) state.arrivals.shift();
  if (doc.sensors) for (const [k, v] of Object.entries(doc.sensors)) showSensor(k, v);
  for (const out of document.querySelectorAll("#axes output")) {
    const part = doc[out.dataset.kind];
    if (part && out.dataset.axis in part) {
      out.textContent = mm(part[out.dataset.axis]) + " mm";
      out.closest("td").classList.remove("stale");
    }
  }
  const errs = (doc.errors || []).join("; ");
  $("readings-source").textContent = source + (errs ? " — " + errs : "");
  $("readings-source").classList.toggle("error", !!errs);
  document.body.classList.remove("stale");
  const gx = $("goto-x");
  const where = doc.encoders || doc.stage;
  if (where && gx.dataset.filled !== "yes") {
    $("goto-x").value = where.x; $("goto-y").value = where.y; $("goto-z").value = where.z;
    gx.dataset.filled = "yes";
  }
}

async function readingsLoop() {
  for (;;) {
    try {
      await stream("/v1/readings/stream?hz=" + LIVE_HZ, (type, doc) => {
        if (type === "reading") showReading(doc, "live readings (idle bench)");
        else if (type === "sample") {
          showReading(doc, `samples of run ${doc.run} (trajectory ${doc.trajectory}, point ${doc.index})`);
        } else if (type === "fault") {
          $("readings-source").textContent = "reading failed: " + doc.detail;
          $("readings-source").classList.add("error");
        }
      });
    } catch (e) {
      $("readings-source").textContent = "live readings lost (" + e.message + "); reconnecting…";
    }
    await sleep(1000);
  }
}

function tick() {
  // how fast readings arrive, and whether they have stopped
  const n = state.arrivals.length;
  if (n >= 2) {
    const rate = (n - 1) / ((state.arrivals[n - 1] - state.arrivals[0]) / 1000);
    $("live-rate").textContent = rate.toFixed(1) + " readings/s";
  }
  if (state.lastReadingAt && Date.now() - state.lastReadingAt > STALE_MS) {
    document.body.classList.add("stale");
    const quiet = Math.round((Date.now() - state.lastReadingAt) / 1000);
    $("live-rate").textContent = state.run && !state.run.over
      ? `the run holds the bench (no sample for ${quiet} s)` // between lines, or writing results
      : `no readings for ${quiet} s`;
  }
}

function sleep(ms) { return new Promise((r) => setTimeout(r, ms)); }

// -- commissioning: moves -----------------------------------------------------------
async function move(to, frame, compensation) {
  if (state.moving) return;
  state.moving = true;
  updateControls();
  $("move-result").textContent = `moving to (${to.map((v) => v.toFixed(4)).join(", ")}) mm, ${frame} frame…`;
  try {
    const body = { to_mm: to, frame };
    if (frame === "orthogonal") body.compensation = compensation;
    const r = await api("POST", "/v1/stage/move", body);
    if (r.status === 200) {
      const d = r.doc;
      const err = d.error_mm ? d.error_mm.map((v) => (v * 1000).toFixed(1)).join(", ") + " µm" : "no encoders";
      $("move-result").textContent = `${d.in_position ? "in position" : "NOT in position"} at command (` +
        d.command_mm.map((v) => v.toFixed(4)).join(", ") + `) mm; error ${err}; ${d.corrections} corrections`;
    } else {
      $("move-result").textContent = "move refused: " + errorText(r.doc);
    }
  } catch (e) {
    $("move-result").textContent = "move failed: " + e.message;
  } finally {
    state.moving = false;
    updateControls();
  }
}

function jog(axis, sign) {
  // from where the encoders are (a move lands closed loop on them); else the controller's MPos
  const r = state.lastReading;
  const pos = r && (r.encoders || r.stage);
  if (!pos) { $("move-result").textContent = "no stage position yet"; return; }
  const step = parseFloat($("jog-step").value) * sign;
  const to = ["x", "y", "z"].map((a) => pos[a] + (a === axis ? step : 0));
  move(to, "stage");
}

function goTo(ev) {
  ev.preventDefault();
  const to = ["x", "y", "z"].map((a) => parseFloat($("goto-" + a).value));
  if (to.some((v) => !Number.isFinite(v))) { $("move-result").textContent = "go-to: three numbers (mm)"; return; }
  const frame = $("goto-frame").value;
  const comp = $("goto-compensation").value;
  if (frame === "orthogonal" && !comp) {
    $("move-result").textContent = "the orthogonal frame needs a completed run's compensation";
    return;
  }
  move(to, frame, comp);
}

// -- run: campaign choice and check ---------------------------------------------------
async function loadCampaigns() {
  const r = await api("GET", "/v1/campaigns");
  const sel = $("campaign-select");
  const keep = sel.value;
  sel.textContent = "";
  el("option", { value: "" }, state.bench && state.bench.campaigns_dir ? "(choose)" : "(no --campaigns-dir)", sel);
  if (r.status === 200) for (const name of r.doc.campaigns) el("option", { value: name }, name, sel);
  sel.value = keep;
}

async function chooseFromDir() {
  const name = $("campaign-select").value;
  $("campaign-file").value = "";
  if (!name) { state.campaign = null; showCheck(null); return; }
  const r = await api("GET", "/v1/campaigns/" + encodeURIComponent(name));
  if (r.status !== 200) { say("campaign " + name + ": " + errorText(r.doc), true); return; }
  const type = name.toLowerCase().endsWith(".json") ? "application/json" : "application/yaml";
  state.campaign = { label: name, body: r.text, type };
  await check();
}

async function chooseFile() {
  const f = $("campaign-file").files[0];
  if (!f) return;
  $("campaign-select").value = "";
  const type = f.name.toLowerCase().endsWith(".json") ? "application/json" : "application/yaml";
  state.campaign = { label: f.name + " (uploaded)", body: await f.text(), type };
  await check();
}

async function check() {
  state.checkOk = false;
  updateControls();
  if (!state.campaign) { showCheck(null); return; }
  const r = await api("POST", "/v1/check", state.campaign.body, state.campaign.type);
  showCheck(r);
}

function hms(s) {
  s = Math.round(s);
  return `${Math.floor(s / 3600)}:${String(Math.floor((s % 3600) / 60)).padStart(2, "0")}:${String(s % 60).padStart(2, "0")}`;
}

function showCheck(r) {
  const box = $("check-result");
  box.textContent = "";
  state.checkOk = false;
  if (r === null) { updateControls(); return; }
  const c = state.campaign;
  if (r.status === 200) {
    const d = r.doc;
    state.checkOk = d.ok;
    box.dataset.ok = d.ok ? "yes" : "no";
    el("p", { class: d.ok ? "ok" : "error" },
      `${c.label}: campaign ${d.name} on bench ${d.bench} — ${d.ok ? "can run" : "refused"}`, box);
    const ul = el("ul", {}, null, box);
    for (const t of d.trajectories) {
      el("li", {}, `${t.name}: ${t.points} points from (${t.first_mm.map((v) => v.toFixed(3)).join(", ")}) to (${t.last_mm.map((v) => v.toFixed(3)).join(", ")}) mm`, ul);
    }
    if (d.until === "decided") {
      el("p", {}, `${d.total_points} points at most, about ${hms(d.duration_s)} at most: until decided in ${d.looks} looks, the run may end early, once every pair is decided`, box);
    } else {
      el("p", {}, `${d.total_points} points, about ${hms(d.duration_s)}`, box);
    }
    for (const n of d.notes) el("p", { class: "hint" }, "note: " + n, box);
    for (const w of d.warnings) el("p", { class: "warn" }, "warning: " + w, box);
    if (d.problems.length) {
      const pl = el("ul", { class: "error", "aria-label": "refusal reasons" }, null, box);
      for (const p of d.problems) el("li", {}, `${p.path}: ${p.reason}`, pl);
    }
  } else {
    box.dataset.ok = "no";
    el("p", { class: "error" }, `${c.label}: ${errorText(r.doc)}`, box);
    const probs = (r.doc && r.doc.problems) || [];
    if (probs.length) {
      const pl = el("ul", { class: "error", "aria-label": "refusal reasons" }, null, box);
      for (const p of probs) el("li", {}, `${p.path || "campaign"}: ${p.reason}`, pl);
    }
  }
  updateControls();
}

// -- run: control and live view --------------------------------------------------------
const ACTIVE = ["queued", "running", "paused"];

function updateControls() {
  const st = state.status ? state.status.state : "unknown";
  const idle = st === "idle" || st === "error";
  const runState = state.run ? state.run.state : null;
  const active = state.run && ACTIVE.includes(runState) && !idle;
  $("start").disabled = !(idle && state.campaign && state.checkOk);
  $("pause").disabled = !(active && (runState === "running" || runState === "queued"));
  $("resume").disabled = !(active && runState === "paused");
  $("abort").disabled = !active;
  const canMove = idle && !state.moving && !!(state.bench && state.bench.stage);
  for (const b of document.querySelectorAll("#jog button")) b.disabled = !canMove;
  $("goto-button").disabled = !canMove;
}

async function start() {
  if (!state.campaign) return;
  $("start").disabled = true;
  const r = await api("POST", "/v1/runs", state.campaign.body, state.campaign.type);
  if (r.status === 202) {
    say("");
    attach(r.doc.id, { state: "queued" });
    await refreshStatus();
  } else {
    say("Start refused: " + errorText(r.doc), true);
    updateControls();
  }
}

async function control(action) {
  if (!state.run) return;
  const r = await api("POST", `/v1/runs/${encodeURIComponent(state.run.id)}/${action}`);
  if (r.status === 200) {
    setRun(r.doc);
  } else {
    say(`${action} refused: ${errorText(r.doc)}`, true);
  }
  await refreshStatus();
}

function setRun(rec) {
  if (!state.run || rec.id !== state.run.id) return;
  state.run.state = rec.state;
  if (rec.progress) setProgress(rec.progress.done, rec.progress.total, rec.progress.may_end_early);
  $("run-state").textContent = rec.state + (rec.reason ? " (" + rec.reason + ")" : "");
  updateControls();
}

// until: decided — total is the planned maximum: the run stops once every pair is decided
const MAY_END_EARLY = " at most; the run may end early, once every pair is decided";

function setProgress(done, total, mayEndEarly) {
  const bar = $("progress");
  state.run.done = done;
  state.run.total = total;
  if (mayEndEarly !== undefined) state.run.mayEndEarly = Boolean(mayEndEarly);
  const of = `${done} of ${total} points` + (state.run.mayEndEarly ? MAY_END_EARLY : "");
  bar.setAttribute("aria-valuemax", String(total));
  bar.setAttribute("aria-valuenow", String(done));
  bar.setAttribute("aria-valuetext", of);
  bar.querySelector(".progress-fill").style.width = total ? (100 * done / total).toFixed(1) + "%" : "0";
  $("progress-text").textContent = of + (state.run.eta ? `, about ${hms(state.run.eta)} left` + (state.run.mayEndEarly ? " at most" : "") : "");
}

function attach(runId, rec) {
  if (state.run && state.run.id === runId) return;
  if (state.runStream) state.runStream.abort();
  state.run = { id: runId, state: (rec && rec.state) || "queued", done: 0, total: 0, trajectory: "—" };
  state.points = new Map();
  state.trajOrder = [];
  state.estimate = null;
  $("run-id").textContent = runId;
  $("run-state").textContent = state.run.state;
  $("run-trajectory").textContent = "—";
  if (rec && rec.progress) setProgress(rec.progress.done, rec.progress.total, rec.progress.may_end_early);
  drawPoints();
  drawEstimate();
  const ctl = new AbortController();
  state.runStream = ctl;
  followRun(runId, ctl.signal);
}

function addPoint(s) {
  color(s.trajectory);
  state.points.set(s.trajectory + "\u0000" + s.index, { trajectory: s.trajectory, index: s.index, s: s.s });
}

async function loadPointsSoFar(runId) {
  const r = await api("GET", `/v1/runs/${encodeURIComponent(runId)}/files/samples.csv`);
  if (r.status !== 200 || typeof r.doc !== "string") return;
  const lines = r.text.split("\n");
  const head = lines[0].split(",");
  const col = (n) => head.indexOf(n);
  for (const line of lines.slice(1)) {
    const f = line.split(",");
    if (f.length !== head.length) continue;
    addPoint({
      trajectory: f[col("trajectory")], index: parseInt(f[col("index")], 10),
      s: [parseFloat(f[col("u_mm")]), parseFloat(f[col("v_mm")]), parseFloat(f[col("w_mm")])],
    });
  }
}

async function followRun(runId, signal) {
  let drawQueued = false;
  const redraw = () => {
    if (drawQueued) return;
    drawQueued = true;
    requestAnimationFrame(() => { drawQueued = false; drawPoints(); });
  };
  let subscribed = false;
  try {
    await stream(`/v1/runs/${encodeURIComponent(runId)}/events`, (type, d) => {
      if (!state.run || state.run.id !== runId) return;
      if (!subscribed) {
        // Points are not replayed to a late subscriber: once this stream is live,
        // the rows already on disk fill the gap (a point in both counts once).
        subscribed = true;
        loadPointsSoFar(runId).then(redraw);
      }
      if (type === "state") setRun(d);
      else if (type === "progress") {
        state.run.eta = d.eta_s;
        setProgress(d.done, d.total, d.may_end_early);
        if (d.trajectory) $("run-trajectory").textContent = d.trajectory;
      } else if (type === "trajectory_start") {
        $("run-trajectory").textContent = d.trajectory;
        color(d.trajectory);
      } else if (type === "sample" && d.sample) {
        addPoint(d.sample);
        redraw();
        wantEstimate();
      } else if (type === "stop") {
        $("readings-source").textContent = `run ${d.status || "ended"}: writing its results and report…`;
      } else if (type === "warning" || type === "fault") {
        say(`${type}: ${d.message || d.error || JSON.stringify(d)}`, type === "fault");
      } else if (type === "end") {
        finished(runId);
      }
    }, signal);
  } catch (e) {
    if (signal.aborted) return;
    say("run events lost: " + e.message, true);
  }
  finished(runId);
}

async function finished(runId) {
  if (!state.run || state.run.id !== runId || state.run.over) return;
  state.run.over = true;
  const r = await api("GET", `/v1/runs/${encodeURIComponent(runId)}`);
  if (r.status === 200) setRun(r.doc);
  await loadPointsSoFar(runId);
  drawPoints();
  await refreshStatus();
  await fetchEstimate();
  await loadHistory();
}

function wantEstimate() {
  if (state.estimateBusy) { state.estimateAgain = true; return; }
  const wait = Math.max(0, 500 - (Date.now() - state.estimateAt));
  state.estimateBusy = true;
  setTimeout(async () => {
    await fetchEstimate();
    state.estimateBusy = false;
    if (state.estimateAgain) { state.estimateAgain = false; wantEstimate(); }
  }, wait);
}

async function fetchEstimate() {
  if (!state.run) return;
  state.estimateAt = Date.now();
  try {
    const r = await api("GET", `/v1/runs/${encodeURIComponent(state.run.id)}/estimate`);
    if (r.status === 200 && r.doc.run === state.run.id) {
      state.estimate = r.doc;
      drawEstimate();
      drawPoints();
    }
  } catch (e) { /* the next point asks again */ }
}

// Three orthographic projections (UV, UW, VW) of the sensor readings, with the
// fitted lines where there is an estimate. Equal scale on both axes of a panel.
function drawPoints() {
  const box = $("projections");
  box.textContent = "";
  const pts = Array.from(state.points.values());
  const panels = [[0, 1, "U", "V"], [0, 2, "U", "W"], [1, 2, "V", "W"]];
  let lo = [Infinity, Infinity, Infinity];
  let hi = [-Infinity, -Infinity, -Infinity];
  for (const p of pts) for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p.s[k]); hi[k] = Math.max(hi[k], p.s[k]); }
  if (!pts.length) { lo = [-1, -1, -1]; hi = [1, 1, 1]; }
  const span = Math.max(...hi.map((h, k) => h - lo[k]), 1e-3) * 1.15;
  const mid = hi.map((h, k) => (h + lo[k]) / 2);
  for (const [a, b, na, nb] of panels) {
    const g = svg("svg", { viewBox: "0 0 200 200", class: "projection", role: "img",
      "aria-label": `points so far in the ${na}${nb} plane: ${pts.length}` }, null);
    box.appendChild(g);
    svg("rect", { x: 0.5, y: 0.5, width: 199, height: 199, class: "frame" }, g);
    const X = (v) => 100 + (v - mid[a]) / span * 190;
    const Y = (v) => 100 - (v - mid[b]) / span * 190;
    const lines = (state.estimate && state.estimate.lines) || {};
    for (const [name, l] of Object.entries(lines)) {
      const half = span;
      const p0 = l.point_mm.map((v, k) => v - l.direction[k] * half);
      const p1 = l.point_mm.map((v, k) => v + l.direction[k] * half);
      svg("line", { x1: X(p0[a]), y1: Y(p0[b]), x2: X(p1[a]), y2: Y(p1[b]), stroke: color(name), class: "fit" }, g);
    }
    for (const p of pts) {
      svg("circle", { cx: X(p.s[a]).toFixed(1), cy: Y(p.s[b]).toFixed(1), r: 2.2, fill: color(p.trajectory) }, g);
    }
    const t = svg("text", { x: 6, y: 194, class: "axis-label" }, g);
    t.textContent = `${na} →, ${nb} ↑ (${span.toFixed(2)} mm across)`;
  }
  const legend = el("p", { class: "legend" }, null, box);
  for (const name of state.trajOrder) {
    const item = el("span", {}, null, legend);
    const sw = el("span", { class: "swatch", "aria-hidden": "true" }, null, item);
    sw.style.background = color(name);
    item.append(" " + name + " ");
  }
}

function drawEstimate() {
  const est = state.estimate;
  const box = $("residuals");
  box.textContent = "";
  const tbody = document.querySelector("#angles tbody");
  tbody.textContent = "";
  if (!est) { $("estimate-note").textContent = "no points yet"; return; }
  $("estimate-note").textContent = `from ${est.rows} points` + (est.reason ? ` — ${est.reason}` : "");
  for (const [name, l] of Object.entries(est.lines)) {
    const sig = l.residuals.sigma_mm.map((v) => v * 1000);
    const rmax = Math.max(...sig, 1e-3);
    const wrap = el("div", { class: "polar" }, null, box);
    const g = svg("svg", { viewBox: "0 0 160 160", role: "img",
      "aria-label": `residuals of ${name}: rms ${(l.rms_residual_mm * 1000).toFixed(2)} µm over ${l.used} points` }, wrap);
    for (const f of [1, 0.5]) svg("circle", { cx: 80, cy: 80, r: 70 * f, class: "ring" }, g);
    svg("line", { x1: 80, y1: 80, x2: 150, y2: 80, class: "ring" }, g);
    l.residuals.eta_deg.forEach((eta, i) => {
      const r = 70 * sig[i] / rmax;
      const t = eta * Math.PI / 180;
      svg("circle", { cx: (80 + r * Math.cos(t)).toFixed(1), cy: (80 - r * Math.sin(t)).toFixed(1), r: 2.4, fill: color(name) }, g);
    });
    el("p", { class: "hint" }, `${name}: σ ≤ ${rmax.toFixed(2)} µm (outer ring), rms ${(l.rms_residual_mm * 1000).toFixed(2)} µm, η from 0° at right`, wrap);
  }
  for (const [pair, a] of Object.entries(est.angles)) {
    const tr = el("tr", { "data-verdict": a.verdict || "" }, null, tbody);
    el("th", { scope: "row" }, pair, tr);
    el("td", {}, a.angle_deg === null ? "—" : a.angle_deg.toFixed(4), tr);
    el("td", {}, a.deviation_deg === null ? "—" : mm(a.deviation_deg, 4), tr);
    el("td", {}, a.U_deg === null || a.U_deg === undefined ? "—" : a.U_deg.toFixed(4), tr);
    el("td", { class: "verdict" }, a.verdict || "—", tr);
  }
}

// -- status, history ---------------------------------------------------------------------
async function refreshStatus() {
  let r;
  try { r = await api("GET", "/v1/status"); } catch (e) {
    $("daemon-state").textContent = "unreachable";
    return;
  }
  if (r.status !== 200) { $("daemon-state").textContent = "HTTP " + r.status; return; }
  state.status = r.doc;
  const d = r.doc;
  $("daemon-state").textContent = d.state + (d.error ? " (" + d.error + ")" : "");
  if (d.run && (!state.run || state.run.id !== d.run)) {
    const rr = await api("GET", `/v1/runs/${encodeURIComponent(d.run)}`);
    attach(d.run, rr.status === 200 ? rr.doc : null);
    await loadHistory();
  }
  if (d.run && state.run && state.run.id === d.run && !state.run.over) {
    setProgress(d.progress.done, d.progress.total, d.progress.may_end_early);
  }
  updateControls();
}

function fileLink(run, name, parent) {
  const href = `/v1/runs/${encodeURIComponent(run.id)}/files/${name}`;
  const a = el("a", { href, target: "_blank", rel: "noopener", "aria-label": `${name} of ${run.id}` }, name, parent);
  a.addEventListener("click", async (ev) => {
    if (!token()) return; // a plain link works without a token
    ev.preventDefault(); // with one, fetch it with the header and open what came
    const win = window.open("", "_blank");
    const resp = await authorised(() => fetch(href, { headers: headers({}), cache: "no-store" }));
    const blob = new Blob([await resp.arrayBuffer()], { type: resp.headers.get("content-type") || "" });
    const url = URL.createObjectURL(blob);
    if (win) win.location = url; else window.location = url;
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  });
  parent.append(" ");
  return a;
}

function skewText(f) {
  if (!f) return "none";
  return ["xy", "xz", "yz"].map((p) => `${p} ${f[p] >= 0 ? "+" : ""}${f[p].toFixed(9)}`).join(", ");
}

async function applyToController(run, button, out) {
  button.disabled = true;
  out.textContent = "writing the skew correction into the controller…";
  try {
    const r = await api("POST", "/v1/stage/compensation", { run: run.id });
    if (r.status === 200) {
      const d = r.doc;
      out.textContent = `before: ${skewText(d.before)}; in force now: ${skewText(d.in_force)} ` +
        `(profile ${d.profile}${d.saved ? ", saved" : ", this session"})`;
    } else {
      out.textContent = "not applied: " + errorText(r.doc);
    }
  } catch (e) {
    out.textContent = "not applied: " + e.message;
  } finally {
    button.disabled = false;
  }
}

async function loadHistory() {
  const r = await api("GET", "/v1/history");
  if (r.status !== 200) return;
  state.history = r.doc;
  const tbody = document.querySelector("#history-table tbody");
  tbody.textContent = "";
  const comp = $("goto-compensation");
  const keep = comp.value;
  comp.textContent = "";
  el("option", { value: "" }, "(none)", comp);
  for (const run of r.doc) {
    const tr = el("tr", { "data-run": run.id, "data-state": run.state }, null, tbody);
    const th = el("th", { scope: "row" }, null, tr);
    el("span", { class: "run-name" }, run.name, th);
    el("br", {}, null, th);
    el("span", { class: "hint" }, `${run.id} — ${run.created}`, th);
    el("td", { class: "state" }, run.state + (run.reason ? ` (${run.reason})` : ""), tr);
    el("td", {}, `${run.progress.done} / ${run.progress.total}`, tr);
    el("td", { class: "verdict" }, run.verdict || "—", tr);
    el("td", {}, Object.entries(run.angles).map(([p, a]) =>
      `${p} ${a.deviation_deg === null ? "—" : mm(a.deviation_deg, 4)}${a.U_deg ? " ± " + a.U_deg.toFixed(4) : ""}`).join(", ") || "—", tr);
    const files = el("td", {}, null, tr);
    for (const f of ["report.html", "results.json"]) if (run.files.includes(f)) fileLink(run, f, files);
    if (run.compensation && run.state === "completed") {
      el("option", { value: run.id }, `${run.name} (${run.id})`, comp);
      if (state.bench && state.bench.stage) {
        // write this run's skew correction into the controller (orthod apply), show before/after
        const b = el("button", { type: "button", class: "apply", "data-run": run.id }, "Apply to the controller", files);
        const out = el("span", { role: "status", class: "apply-result", "aria-label": `applied ${run.id}` }, "", files);
        b.addEventListener("click", () => applyToController(run, b, out));
      }
    }
  }
  comp.value = keep;
}

// -- start ----------------------------------------------------------------------------------
async function main() {
  $("start").addEventListener("click", start);
  $("pause").addEventListener("click", () => control("pause"));
  $("resume").addEventListener("click", () => control("resume"));
  $("abort").addEventListener("click", () => control("abort"));
  $("check-button").addEventListener("click", check);
  $("campaign-select").addEventListener("change", chooseFromDir);
  $("campaign-file").addEventListener("change", chooseFile);
  $("campaign-form").addEventListener("submit", (ev) => ev.preventDefault());
  $("goto").addEventListener("submit", goTo);
  for (const b of document.querySelectorAll("#jog button")) {
    b.addEventListener("click", () => jog(b.dataset.axis, parseFloat(b.dataset.sign)));
  }
  updateControls();
  const r = await api("GET", "/v1/bench");
  if (r.status !== 200) { say("bench: " + errorText(r.doc), true); return; }
  state.bench = r.doc;
  $("bench-name").textContent = "— bench " + r.doc.name + (r.doc.simulated ? " (simulated)" : "");
  document.title = "orthod — " + r.doc.name;
  buildGauges();
  if (!r.doc.encoders) $("row-encoder").hidden = true;
  if (!r.doc.stage) $("row-stage").hidden = true;
  await refreshStatus();
  await Promise.all([loadCampaigns(), loadHistory()]);
  readingsLoop();
  setInterval(tick, 500);
  setInterval(refreshStatus, 1000);
  setInterval(() => { if (!state.run || state.run.over) loadHistory(); }, 15000);
}

document.addEventListener("DOMContentLoaded", () => {
  main().catch((e) => say("page error: " + e.message, true));
});
