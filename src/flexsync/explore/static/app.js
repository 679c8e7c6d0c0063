// flexsync explore: the page. It holds a scenario document (the plain form of a
// scenario file), edits it from the controls, and sends it whole to the server on
// every change; the server validates, simulates and finds the roots.
"use strict";

const S = {
  doc: null, startLabel: "", defaults: null,
  client: Math.random().toString(36).slice(2, 12),
  seq: 0, drawnSeq: -1, rootsSeq: -1, rootsFor: -1, latencies: [],
  sim: null, roots: null, B: null, aborts: {}, memory: {}, frame: 0, playing: false,
};
window.explore = S;

const COLORS = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2",
  "#ca8a04", "#db2777", "#4b5563", "#65a30d", "#7c3aed", "#0d9488"];
const FONT = "system-ui, -apple-system, 'Segoe UI', Roboto, 'DejaVu Sans', sans-serif";
const $ = (id) => document.getElementById(id);

// ---------------------------------------------------------------- document paths

function parsePath(path) {
  const out = [];
  for (const part of path.split(".")) {
    const m = part.match(/^([^\[]*)((\[\d+\])*)$/);
    if (m[1]) out.push(m[1]);
    for (const idx of (m[2].match(/\d+/g) || [])) out.push(Number(idx));
  }
  return out;
}
function getPath(obj, path) {
  let node = obj;
  for (const key of parsePath(path)) {
    if (node === null || typeof node !== "object") return undefined;
    node = node[key];
  }
  return node;
}
function setPath(obj, path, value) {
  const keys = parsePath(path);
  let node = obj;
  keys.slice(0, -1).forEach((key, i) => {
    if (node[key] === null || typeof node[key] !== "object") {
      node[key] = typeof keys[i + 1] === "number" ? [] : {};
    }
    node = node[key];
  });
  const last = keys[keys.length - 1];
  if (value === undefined) delete node[last]; else node[last] = value;
}

// ---------------------------------------------------------------- values in fields

const NUMBER = /^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$/;
function parseNumber(text) {
  const t = text.trim();
  if (t === "") return undefined;
  return NUMBER.test(t) ? Number(t) : t;  // not a number: the server says what is wrong
}
function parseInteger(text) {
  const t = text.trim();
  if (t === "") return undefined;
  return /^[-+]?\d+$/.test(t) ? parseInt(t, 10) : t;
}
function parseNumbers(text) {
  const t = text.trim();
  if (t.startsWith("{") || t.startsWith("[")) {
    try { return JSON.parse(t); } catch (e) { return t; }
  }
  if (t.includes(",")) return t.split(",").map((x) => parseNumber(x) ?? x);
  return parseNumber(t);
}
const PARSE = { number: parseNumber, int: parseInteger, numbers: parseNumbers, text: (t) => t };
function show(value) {
  if (value === undefined || value === null) return "";
  if (Array.isArray(value)) {
    return value.every((v) => typeof v !== "object") ? value.join(", ") : JSON.stringify(value);
  }
  if (typeof value === "object") return JSON.stringify(value);
  return String(value);
}
function fmt(x, digits = 4) {
  if (x === null || x === undefined) return "–";
  if (x === 0) return "0";
  const a = Math.abs(x);
  return (a >= 1e-3 && a < 1e5) ? Number(x.toPrecision(digits)).toString() : x.toExponential(digits - 1);
}

// ---------------------------------------------------------------- controls

function field(container, { label, path, kind = "number", unit = "", placeholder = "" }) {
  const wrap = document.createElement("label");
  wrap.className = "field";
  wrap.textContent = label + (unit ? ` [${unit}]` : "");
  const input = document.createElement("input");
  input.type = "text";
  input.spellcheck = false;
  input.dataset.path = path;
  input.dataset.kind = kind;
  input.placeholder = placeholder;
  input.value = show(getPath(S.doc, path));
  input.addEventListener("input", (ev) => {
    setPath(S.doc, path, PARSE[kind](input.value));
    changed(ev);
  });
  const msg = document.createElement("p");
  msg.className = "msg";
  wrap.append(input, msg);
  container.append(wrap);
  return input;
}
function select(container, { label, path, options }) {
  const wrap = document.createElement("label");
  wrap.className = "field";
  wrap.textContent = label;
  const sel = document.createElement("select");
  sel.dataset.path = path;
  for (const o of options) sel.add(new Option(o, o));
  sel.value = getPath(S.doc, path) ?? options[0];
  sel.addEventListener("change", (ev) => { setPath(S.doc, path, sel.value); changed(ev); });
  const msg = document.createElement("p");
  msg.className = "msg";
  wrap.append(sel, msg);
  container.append(wrap);
}

const GAINS = {
  paper: [["lam1", "λ1", "1/s"], ["lam2", "Λ2", "1/s"], ["kd1", "Kd1", "N m s/rad"],
    ["kd2", "Kd2", "N m s/rad"], ["b1", "b1", "N m s/rad"], ["b2", "b2", "N m s/rad"]],
  rigid: [["kp", "Kp", "N m/rad"], ["kd", "Kd", "N m s/rad"]],
  pd: [["kp", "Kp", "N m/rad"], ["kd", "Kd", "N m s/rad"]],
};
const ROBOT_FIELDS = [["inertia", "link inertia I", "kg m²"], ["link_damping", "link damping B", "N m s/rad"],
  ["gravity", "gravity Mgl", "N m"], ["motor_inertia", "motor inertia J", "kg m²"],
  ["stiffness", "spring stiffness K", "N m/rad"]];
const CHANNELS = {
  sine: [["mean", "mean delay", "s", 0.5], ["amplitude", "amplitude", "s", 0.2], ["frequency", "frequency", "Hz", 0.1]],
  jitter: [["minimum", "smallest delay", "s", 0.3], ["spread", "jitter width", "s", 0.4], ["period", "redrawn every", "s", 0.5]],
  sampled: [["rate", "packets per second", "Hz", 50], ["delay", "transport delay", "s", 0.1], ["loss", "loss probability", "", 0.1]],
};

function controllerKind() {
  const c = S.doc.controller || {};
  const type = c.type || "paper";
  return type === "paper" ? `paper${c.proposition === 1 ? 1 : 2}` : type;
}
function commonDelay() {
  const d = S.doc.delays;
  if (typeof d === "number") return d;
  if (d && Array.isArray(d.per_edge)) {
    return Math.max(0, ...d.per_edge.map((e) => (Array.isArray(e) ? Number(e[2]) : Number(e)) || 0));
  }
  return 0;
}

function renderControls() {
  const doc = S.doc;
  // delay
  const perEdge = typeof doc.delays === "object" && doc.delays !== null;
  const channels = Boolean(doc.channels);
  document.querySelector(`input[name=delay-mode][value=${perEdge ? "edge" : "all"}]`).checked = true;
  $("delay-all").hidden = perEdge || channels;
  $("delay-edges").hidden = !perEdge || channels;
  $("delay-mode").hidden = channels;
  $("delay-note").hidden = !channels;
  if (!perEdge) { $("delay").value = commonDelay(); $("delay-value").value = show(doc.delays ?? 0); }
  renderEdgeDelays();
  // controller
  $("controller").value = controllerKind();
  const gains = $("gains");
  gains.replaceChildren();
  const grid = document.createElement("div");
  grid.className = "row2";
  const type = (doc.controller && doc.controller.type) || "paper";
  for (const [key, label, unit] of GAINS[type] || []) {
    field(grid, { label, path: `controller.${key}`, kind: "numbers", unit, placeholder: "default" });
  }
  gains.append(grid);
  // network
  const net = doc.network || {};
  $("network").value = net.generator && ["cycle", "complete", "star", "path"].includes(net.generator)
    ? net.generator : "edges";
  $("edges-field").hidden = $("network").value !== "edges";
  $("edges").value = "";
  if (net.edges) {
    $("edges").value = net.edges.map((e, k) => [...e, ...(net.weights ? [net.weights[k]] : [])].join(" ")).join("\n");
  }
  const agents = $("agents-field");
  agents.replaceChildren();
  if (doc.robots && doc.robots.n_agents !== undefined) {
    field(agents, { label: "robots", path: "robots.n_agents", kind: "int" });
  }
  // robots
  const robots = $("robots");
  robots.replaceChildren();
  if (doc.robots && doc.robots.type === "arm") {
    const p = document.createElement("p");
    p.className = "field";
    p.textContent = "planar arms: their parameters are edited in the scenario file";
    robots.append(p);
  } else {
    const preset = doc.robots && doc.robots.preset ? `from preset "${doc.robots.preset}"` : "";
    const grid2 = document.createElement("div");
    grid2.className = "row2";
    for (const [key, label, unit] of ROBOT_FIELDS) {
      field(grid2, { label, path: `robots.plant.${key}`, kind: "numbers", unit, placeholder: preset });
    }
    field(grid2, { label: "model inertia D", path: "robots.model.inertia", kind: "numbers",
      unit: "kg m²", placeholder: "as the plant" });
    robots.append(grid2);
  }
  field(robots, { label: "initial link angles q1(0)", path: "initial.q1_0", kind: "numbers", unit: "rad" });
  // channels
  const ch = doc.channels;
  $("channels").value = ch && CHANNELS[ch.kind] ? ch.kind : "constant";
  const params = $("channel-params");
  params.replaceChildren();
  if (ch && CHANNELS[ch.kind]) {
    const grid3 = document.createElement("div");
    grid3.className = "row2";
    for (const [key, label, unit] of CHANNELS[ch.kind]) {
      field(grid3, { label, path: `channels.${key}`, unit });
    }
    params.append(grid3);
  }
  // simulation
  const sim = $("simulation");
  sim.replaceChildren();
  const grid4 = document.createElement("div");
  grid4.className = "row2";
  field(grid4, { label: "duration t_end", path: "simulation.t_end", unit: "s" });
  field(grid4, { label: "step dt", path: "simulation.dt", unit: "s", placeholder: "0.001" });
  select(grid4, { label: "solver", path: "simulation.solver", options: S.defaults.solvers });
  field(grid4, { label: "tolerance rtol", path: "simulation.rtol", placeholder: "1e-6" });
  field(grid4, { label: "record every", path: "simulation.save_every", kind: "int", placeholder: "1" });
  sim.append(grid4);
}

function renderEdgeDelays() {
  const box = $("delay-edges");
  box.replaceChildren();
  const d = S.doc.delays;
  if (!(d && typeof d === "object" && Array.isArray(d.per_edge))) return;
  d.per_edge.forEach((entry, k) => {
    const row = document.createElement("div");
    row.className = "edge-row";
    const name = document.createElement("span");
    name.textContent = Array.isArray(entry) ? `${entry[0] + 1} → ${entry[1] + 1}` : `channel ${k + 1}`;
    const input = document.createElement("input");
    input.type = "text";
    input.dataset.path = `delays.per_edge[${k}]`;
    input.value = show(Array.isArray(entry) ? entry[2] : entry);
    input.addEventListener("input", (ev) => {
      const v = parseNumber(input.value);
      if (Array.isArray(entry)) entry[2] = v; else d.per_edge[k] = v;
      changed(ev);
    });
    const unit = document.createElement("span");
    unit.className = "unit";
    unit.textContent = "s";
    row.append(name, input, unit);
    box.append(row);
  });
}

function wireControls() {
  const slider = $("delay"), box = $("delay-value");
  slider.addEventListener("input", (ev) => {
    S.doc.delays = Number(slider.value);
    box.value = slider.value;
    changed(ev);
  });
  box.addEventListener("input", (ev) => {
    const v = parseNumber(box.value);
    S.doc.delays = v === undefined ? 0 : v;
    if (typeof v === "number") slider.value = v;
    changed(ev);
  });
  for (const radio of document.querySelectorAll("input[name=delay-mode]")) {
    radio.addEventListener("change", (ev) => {
      const common = commonDelay();
      if (radio.value === "edge") {
        const g = S.sim && S.sim.graph;
        S.doc.delays = g
          ? { per_edge: g.senders.map((s, k) => [s, g.receivers[k], common]) }
          : { per_edge: [] };
      } else {
        S.doc.delays = common;
      }
      renderControls();
      changed(ev);
    });
  }
  $("controller").addEventListener("change", (ev) => {
    const kind = $("controller").value;
    S.memory[controllerKind()] = S.doc.controller;
    const paper = S.memory.paper2 || S.memory.paper1 || S.defaults.controller.paper;
    const base = {
      paper2: { ...paper, proposition: 2 },
      paper1: { ...paper, proposition: 1, b1: 0.0, b2: 0.0 },
      rigid: S.defaults.controller.rigid,
      pd: S.defaults.controller.pd,
    }[kind];
    S.doc.controller = structuredClone(S.memory[kind] || base);
    if (kind === "paper1") S.doc.delays = 0.0;  // Proposition 1 assumes no delay (A.1)
    if (kind === "paper2" && !S.memory.paper2 && !S.doc.controller.b1) S.doc.controller.b1 = 0.5;
    renderControls();
    changed(ev);
  });
  $("network").addEventListener("change", (ev) => {
    const kind = $("network").value;
    if (kind === "edges") {
      const g = S.sim && S.sim.graph;
      if (g) {
        S.doc.network = { edges: g.senders.map((s, k) => [s, g.receivers[k]]) };
        if (g.weights.some((w) => w !== 1)) S.doc.network.weights = g.weights;
      }
    } else {
      S.doc.network = { generator: kind, ...(kind === "path" ? { directed: false } : {}) };
    }
    if (typeof S.doc.delays === "object") S.doc.delays = commonDelay();
    renderControls();
    changed(ev);
  });
  $("edges").addEventListener("input", (ev) => {
    const lines = $("edges").value.split("\n").map((l) => l.trim()).filter((l) => l);
    const rows = lines.map((l) => l.split(/[\s,]+/).map((x) => parseNumber(x) ?? x));
    const net = { edges: rows.map((r) => r.slice(0, 2)) };
    if (rows.some((r) => r.length > 2)) net.weights = rows.map((r) => (r.length > 2 ? r[2] : 1.0));
    S.doc.network = net;
    changed(ev);
  });
  $("channels").addEventListener("change", (ev) => {
    const kind = $("channels").value;
    const common = commonDelay();
    if (kind === "constant") {
      delete S.doc.channels;
      S.doc.delays = S.memory.delays ?? 0.5;
    } else {
      if (S.doc.delays !== undefined) S.memory.delays = S.doc.delays;
      delete S.doc.delays;  // the channels set every channel's delay
      const ch = { kind };
      for (const [key, , , value] of CHANNELS[kind]) ch[key] = value;
      if (kind === "sine") ch.mean = Math.max(common, 0.3);
      if (kind === "sampled") ch.delay = common;
      S.doc.channels = ch;
      if (S.doc.simulation && S.doc.simulation.solver && !S.doc.simulation.solver.startsWith("rk4")) {
        S.doc.simulation.solver = "rk4";
      }
    }
    renderControls();
    changed(ev);
  });
  $("start").addEventListener("change", () => loadStart($("start").value));
  $("pin").addEventListener("click", pinB);
  $("unpin").addEventListener("click", () => { S.B = null; $("unpin").hidden = true; drawAll(); });
  $("export-scenario").addEventListener("click", exportScenario);
  $("export-netcdf").addEventListener("click", () => exportData("netcdf"));
  $("export-csv").addEventListener("click", () => exportData("csv"));
  for (const span of document.querySelectorAll(".dl")) {
    for (const format of ["png", "svg"]) {
      const a = document.createElement("a");
      a.textContent = format.toUpperCase();
      a.title = `save this figure as ${format.toUpperCase()}`;
      a.addEventListener("click", () => Plotly.downloadImage($(span.dataset.plot),
        { format, filename: span.dataset.plot.replace("plot-", "flexsync-"), width: 900, height: 420 }));
      span.append(a);
    }
  }
  $("play").addEventListener("click", togglePlay);
  $("scrub").addEventListener("input", () => { S.frame = Number($("scrub").value); drawRobots(); });
  window.addEventListener("resize", () => {
    for (const id of ["plot-angles", "plot-disagreement", "plot-torques", "plot-roots", "plot-network"]) {
      Plotly.Plots.resize($(id));
    }
    drawRobots();
  });
}

// ---------------------------------------------------------------- talking to the server

// POST a JSON body; the answer as {status, ok, data} (data: parsed JSON, or a Blob with
// blob = true), or null when a newer request of the same kind aborted it.
async function post(url, body, kind, blob = false) {
  if (kind) {
    if (S.aborts[kind]) S.aborts[kind].abort();
    S.aborts[kind] = new AbortController();
  }
  try {
    const res = await fetch(url, {
      method: "POST", headers: { "content-type": "application/json" },
      body: JSON.stringify(body), signal: kind ? S.aborts[kind].signal : undefined,
    });
    const data = blob && res.ok ? await res.blob() : await res.json();
    return { status: res.status, ok: res.ok, data };
  } catch (e) {
    if (e.name === "AbortError") return null;
    setStatus("failed", `the server does not answer (${e.message})`);
    return null;
  }
}

function setStatus(state, text) {
  const el = $("status");
  el.dataset.state = state;
  el.textContent = text;
}

let progressTimer = null;
function watchProgress(seq) {
  clearTimeout(progressTimer);
  const poll = async () => {
    if (seq !== S.seq || (S.drawnSeq === seq && S.rootsSeq === seq)) return;
    try {
      const st = await (await fetch("/api/status")).json();
      if (seq !== S.seq) return;
      if (st.compiling) setStatus("busy", st.compiling);
      else if (st.stage) setStatus("busy", `${st.stage}… ${st.stage_s.toFixed(1)} s`);
      else if (!st.ready) setStatus("busy", "warming up…");
    } catch (e) { /* the next poll tries again */ }
    progressTimer = setTimeout(poll, 300);
  };
  progressTimer = setTimeout(poll, 250);
}

function changed(ev) {
  update(ev && ev.timeStamp !== undefined ? ev.timeStamp : performance.now());
}

async function update(t0 = performance.now()) {
  const seq = ++S.seq;
  if (S.aborts.roots) S.aborts.roots.abort();
  setStatus("busy", "simulating…");
  watchProgress(seq);
  const body = { document: S.doc, client: S.client, seq };
  const res = await post("/api/simulate", body, "sim");
  if (!res || seq !== S.seq) return;
  const data = res.data;
  if (res.status === 422) { showIssues(data.issues); return; }
  if (res.status === 409) return;
  if (!data.ok) { setStatus("failed", data.error || `error ${res.status}`); return; }
  clearIssues();
  S.sim = data;
  const received = performance.now() - t0;
  await drawSim();
  const simMs = performance.now() - t0;
  S.drawnSeq = seq;
  const entry = { seq, sim_ms: simMs, received_ms: received, server_sim_ms: 1e3 * data.elapsed_s, roots_ms: null };
  S.latencies.push(entry);
  $("latency").textContent = `${Math.round(simMs)} ms`;
  $("latency-sub").textContent = `simulation ${Math.round(entry.server_sim_ms)} ms of it`;
  setStatus("busy", data.status === "success" ? "finding roots…" : data.message);
  const rres = await post("/api/roots", body, "roots");
  if (!rres || seq !== S.seq || rres.status === 409) return;
  const roots = rres.data;
  S.roots = roots.ok ? roots : { available: false, message: roots.error || "roots failed" };
  S.rootsFor = seq;
  await Promise.all([drawRoots(), drawDisagreement()]);
  S.rootsSeq = seq;
  entry.roots_ms = performance.now() - t0;
  $("latency-sub").textContent = `sim ${Math.round(entry.server_sim_ms)} ms; roots by ${Math.round(entry.roots_ms)} ms`;
  if (data.status !== "success") setStatus("failed", `diverged: ${data.message}`);
  else setStatus("ready", `ready: ${describe(S.doc)}`);
}

function clearIssues() {
  for (const el of document.querySelectorAll(".field.invalid")) el.classList.remove("invalid");
  for (const el of document.querySelectorAll(".field .msg, .error")) el.textContent = "";
}
function showIssues(issues) {
  clearIssues();
  const inputs = [...document.querySelectorAll("[data-path]")].filter((el) => el.offsetParent !== null);
  for (const issue of issues) {
    const p = issue.path;
    const matches = inputs.filter((el) => {
      const q = el.dataset.path;
      return p === q || p.startsWith(q + ".") || p.startsWith(q + "[") || q.startsWith(p + ".");
    }).sort((a, b) => b.dataset.path.length - a.dataset.path.length);
    const text = `${p ? p + ": " : ""}${issue.message}`;
    const fieldEl = matches.length ? matches[0].closest(".field") : null;
    if (fieldEl && fieldEl.querySelector(".msg")) {
      fieldEl.classList.add("invalid");
      const msg = fieldEl.querySelector(".msg");
      msg.textContent = msg.textContent ? `${msg.textContent}; ${text}` : text;
      continue;
    }
    const top = p.split(/[.\[]/)[0];
    const box = document.querySelector(`.error[data-error-for="${top}"]`) || document.querySelector('.error[data-error-for=""]');
    box.textContent = box.textContent ? `${box.textContent}\n${text}` : text;
  }
  const n = issues.length;
  setStatus("invalid", `invalid setup: ${n} problem${n === 1 ? "" : "s"} (see the fields)`);
}

async function loadStart(key) {
  const res = await fetch(`/api/start?key=${encodeURIComponent(key)}`);
  const data = await res.json();
  S.defaults = data.defaults;
  S.startLabel = data.label;
  S.doc = data.document;
  S.memory = {};
  const sel = $("start");
  if (!sel.options.length) for (const s of data.starts) sel.add(new Option(s.label, s.key));
  sel.value = data.key;
  renderControls();
  await update();
}

// ---------------------------------------------------------------- exports and A/B

function download(blob, name) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.append(a);
  a.click();
  setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
}
async function exportScenario() {
  const doc = { ...S.doc, name: `${S.startLabel}, explored: ${describe(S.doc)}` };
  const res = await post("/api/export/scenario", { document: doc, start: S.startLabel }, null, true);
  if (!res) return;
  if (!res.ok) { if (res.data.issues) showIssues(res.data.issues); else setStatus("failed", res.data.error); return; }
  download(res.data, "scenario.toml");
}
async function exportData(format) {
  setStatus("busy", `exporting ${format}…`);
  const res = await post(`/api/export/${format}`, { document: S.doc }, null, true);
  if (!res) return;
  if (!res.ok) { setStatus("failed", res.data.error || "export failed"); return; }
  download(res.data, format === "netcdf" ? "result.nc" : "result.csv");
  setStatus("ready", `exported ${format}`);
}
function describe(doc) {
  const c = doc.controller || {};
  const law = { paper1: "paper P1", paper2: "paper P2", rigid: "rigid P+d", pd: "motor PD" }[
    (c.type || "paper") === "paper" ? `paper${c.proposition === 1 ? 1 : 2}` : c.type];
  const d = typeof doc.delays === "number" ? `${doc.delays} s` : "per-channel delays";
  return `${law}, ${d}`;
}
function pinB() {
  if (!S.sim) return;
  S.B = { doc: structuredClone(S.doc), sim: S.sim, roots: S.roots, label: describe(S.doc) };
  $("unpin").hidden = false;
  drawAll();
}

// ---------------------------------------------------------------- views

function baseLayout(extra = {}) {
  return {
    margin: { l: 62, r: 14, t: 10, b: 42 },
    font: { family: FONT, size: 12, color: "#1d2733" },
    paper_bgcolor: "#fff", plot_bgcolor: "#fff",
    xaxis: { title: { text: "t [s]", standoff: 6 }, gridcolor: "#edf0f4", zeroline: false, linecolor: "#c9d1dc", ticks: "outside", tickcolor: "#c9d1dc" },
    yaxis: { gridcolor: "#edf0f4", zeroline: false, linecolor: "#c9d1dc", ticks: "outside", tickcolor: "#c9d1dc" },
    legend: { x: 1, xanchor: "right", y: 1, bgcolor: "rgba(255,255,255,.8)", font: { size: 11 }, traceorder: "normal" },
    showlegend: true,
    ...extra,
  };
}
const CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["select2d", "lasso2d"] };

function robotTraces(sim, key, bandKey, unit, dashed) {
  const traces = [];
  const tag = dashed ? "B: " : "";
  if (sim[bandKey]) {
    traces.push({ x: sim.t, y: sim[bandKey][0], mode: "lines", line: { width: 0 }, hoverinfo: "skip", showlegend: false });
    traces.push({ x: sim.t, y: sim[bandKey][1], mode: "lines", line: { width: 0 }, fill: "tonexty",
      fillcolor: dashed ? "rgba(100,116,139,.10)" : "rgba(37,99,235,.10)", name: `${tag}all ${sim.n_agents} robots`, hoverinfo: "skip" });
  }
  sim[key].forEach((y, k) => {
    traces.push({
      x: sim.t, y, mode: "lines", name: `${tag}robot ${sim.robots[k] + 1}`,
      line: { color: COLORS[k % COLORS.length], width: dashed ? 1.2 : 1.7, dash: dashed ? "dash" : "solid" },
      opacity: dashed ? 0.55 : 1, showlegend: sim.robots.length <= 6 || k < 6,
      hovertemplate: `${tag}robot ${sim.robots[k] + 1}: %{y:.4g} ${unit}<extra></extra>`,
    });
  });
  return traces;
}

function drawAngles() {
  const traces = [...(S.B ? robotTraces(S.B.sim, "q1_deg", "band_deg", "deg", true) : []),
    ...robotTraces(S.sim, "q1_deg", "band_deg", "deg", false)];
  return Plotly.react("plot-angles", traces, baseLayout({ yaxis: { ...baseLayout().yaxis, title: { text: "q1 [deg]" } } }), CONFIG);
}
function drawTorques() {
  if (!S.sim.u) return Promise.resolve();
  const traces = [...(S.B && S.B.sim.u ? robotTraces(S.B.sim, "u", "band_u", "N m", true) : []),
    ...robotTraces(S.sim, "u", "band_u", "N m", false)];
  return Plotly.react("plot-torques", traces, baseLayout({ yaxis: { ...baseLayout().yaxis, title: { text: "u [N m]" } } }), CONFIG);
}
function slopeLine(sim, rate) {
  // exp(-rate t) through the disagreement where it is still well above rounding
  const d = sim.disagreement, t = sim.t;
  const floor = Math.max(1e-10 * sim.initial_disagreement, 1e-300);
  let k = d.length - 1;
  while (k > 0 && !(d[k] > floor)) k--;
  if (!(d[k] > 0)) return null;
  const ta = t[k], da = 2 * d[k];  // parallel to the curve, just above it
  const t0 = Math.max(0, ta - Math.log(6 * sim.initial_disagreement / da) / rate);
  // ... and no further down than a decade below the lowest simulated value
  const lowest = Math.min(...d.filter((v) => v > 0));
  const t1 = Math.min(sim.t_end, ta + Math.log(10 * da / lowest) / rate);
  const xs = [], ys = [];
  for (let i = 0; i <= 60; i++) {
    const x = t0 + (t1 - t0) * i / 60;
    xs.push(x); ys.push(da * Math.exp(-rate * (x - ta)));
  }
  return { xs, ys };
}
function drawDisagreement() {
  const traces = [];
  if (S.B) {
    traces.push({ x: S.B.sim.t, y: S.B.sim.disagreement, mode: "lines", name: `B: ${S.B.label}`,
      line: { color: "#64748b", width: 1.6, dash: "dash" } });
  }
  traces.push({ x: S.sim.t, y: S.sim.disagreement, mode: "lines", name: S.B ? `A: ${describe(S.doc)}` : "simulated",
    line: { color: "#2563eb", width: 2 }, hovertemplate: "%{y:.3e} rad at %{x:.2f} s<extra></extra>" });
  const r = S.roots;
  if (r && r.available && r.rate > 0 && S.rootsFor === S.drawnSeq) {
    const line = slopeLine(S.sim, r.rate);
    if (line) {
      traces.push({ x: line.xs, y: line.ys, mode: "lines", name: `certified rate ${fmt(r.rate, 3)} 1/s`,
        line: { color: "#ea580c", width: 1.6, dash: "dot" }, hoverinfo: "skip" });
    }
  }
  return Plotly.react("plot-disagreement", traces, baseLayout({
    yaxis: { ...baseLayout().yaxis, type: "log", title: { text: "[rad]" }, exponentformat: "power" },
  }), CONFIG);
}
function drawRoots() {
  drawCards();  // the cards show the rate too
  const r = S.roots;
  const traces = [];
  const shapes = [];
  const annotations = [];
  if (S.B && S.B.roots && S.B.roots.available) {
    const b = S.B.roots.roots;
    traces.push({ x: b.re, y: b.im, mode: "markers", name: `B: ${S.B.label}`,
      marker: { symbol: "triangle-up-open", size: 8, color: "#64748b" } });
  }
  if (r && r.available) {
    const kinds = [["visible", "roots", { symbol: "circle", size: 8, color: "#2563eb" }],
      ["hidden", "hidden (motor filter)", { symbol: "circle-open", size: 8, color: "#94a3b8" }],
      ["consensus", "consensus mode (0)", { symbol: "x", size: 9, color: "#111827" }]];
    for (const [kind, name, marker] of kinds) {
      const idx = r.roots.kind.map((k, i) => (k === kind ? i : -1)).filter((i) => i >= 0);
      if (!idx.length) continue;
      traces.push({ x: idx.map((i) => r.roots.re[i]), y: idx.map((i) => r.roots.im[i]), mode: "markers", name, marker,
        hovertemplate: "%{x:.4g} %{y:+.4g}i<extra></extra>" });
    }
    shapes.push({ type: "line", xref: "x", yref: "paper", x0: -r.rate, x1: -r.rate, y0: 0, y1: 1,
      line: { color: "#ea580c", width: 1.4, dash: "dot" } });
    shapes.push({ type: "rect", xref: "x", yref: "paper", x0: 0, x1: Math.max(1, r.rate), y0: 0, y1: 1,
      fillcolor: "rgba(220,38,38,.06)", line: { width: 0 }, layer: "below" });
    annotations.push({ x: -r.rate, y: 0, xref: "x", yref: "paper", text: `−rate = ${fmt(-r.rate, 3)}`,
      showarrow: false, xanchor: "left", yanchor: "bottom", font: { size: 11, color: "#c2410c" }, xshift: 4 });
  } else {
    annotations.push({ x: 0.5, y: 0.5, xref: "paper", yref: "paper", showarrow: false,
      text: r ? r.message : "finding roots…", font: { size: 13, color: "#6a7685" } });
  }
  const vis = r && r.available ? r.roots.re.filter((x, i) => r.roots.kind[i] !== "hidden") : [];
  const left = vis.length ? Math.min(...vis) : -1;
  const right = vis.length ? Math.max(...vis, 0) : 0;
  const span = Math.max(right - left, 0.2);
  const lay = baseLayout({ shapes, annotations });
  lay.legend = { orientation: "h", x: 0, y: 1.01, yanchor: "bottom", font: { size: 11 } };
  lay.margin = { ...lay.margin, t: 26 };
  lay.xaxis = { ...lay.xaxis, title: { text: "Re λ [1/s]", standoff: 6 }, zeroline: true, zerolinecolor: "#9aa5b4",
    range: [left - 0.12 * span, right + 0.12 * span] };
  lay.yaxis = { ...lay.yaxis, title: { text: "Im λ [rad/s]" }, zeroline: true, zerolinecolor: "#d5dbe3" };
  return Plotly.react("plot-roots", traces, lay, CONFIG);
}
let drawnGraph = null;
function drawNetwork() {
  const g = S.sim.graph;
  const key = JSON.stringify(g);
  if (key === drawnGraph) return Promise.resolve();  // the same network: nothing to redraw
  drawnGraph = key;
  const n = g.n;
  const pos = [...Array(n).keys()].map((i) => {
    const a = Math.PI / 2 - 2 * Math.PI * i / n;
    return [Math.cos(a), Math.sin(a)];
  });
  const annotations = [];
  const labels = n <= 16 && g.senders.length <= 40;
  const pairs = new Set(g.senders.map((s, k) => `${s},${g.receivers[k]}`));
  const lineX = [], lineY = [];
  g.senders.forEach((s, k) => {
    const r = g.receivers[k];
    let [x0, y0] = pos[s], [x1, y1] = pos[r];
    const dx = x1 - x0, dy = y1 - y0, len = Math.hypot(dx, dy) || 1;
    const off = pairs.has(`${r},${s}`) ? 0.035 : 0;  // both ways: two arrows side by side
    const nx = -dy / len * off, ny = dx / len * off;
    x0 += nx; y0 += ny; x1 += nx; y1 += ny;
    if (labels) {
      annotations.push({ x: x1, y: y1, ax: x0, ay: y0, xref: "x", yref: "y", axref: "x", ayref: "y",
        showarrow: true, arrowhead: 2, arrowsize: 1.1, arrowwidth: 1.5, arrowcolor: "#8492a6",
        standoff: 13, startstandoff: 13, text: "" });
      const ch = g.channels && g.channels[k];
      const text = ch ? ch.replace("Delay", "") : `${fmt(g.delays[k], 3)} s`;
      const lx = (x0 + x1) / 2 + (off ? nx * 3.2 : -dy / len * 0.07), ly = (y0 + y1) / 2 + (off ? ny * 3.2 : dx / len * 0.07);
      annotations.push({ x: lx, y: ly, text, showarrow: false, font: { size: 11, color: "#334155" },
        bgcolor: "rgba(255,255,255,.85)" });
    } else {
      lineX.push(x0, x1, null); lineY.push(y0, y1, null);
    }
  });
  const traces = [];
  if (!labels) traces.push({ x: lineX, y: lineY, mode: "lines", line: { color: "#b6c0cd", width: 1 }, hoverinfo: "skip", showlegend: false });
  traces.push({ x: pos.map((p) => p[0]), y: pos.map((p) => p[1]), mode: n <= 24 ? "markers+text" : "markers",
    text: pos.map((_, i) => String(i + 1)), textfont: { color: "#fff", size: 12 },
    marker: { size: n <= 24 ? 24 : 8, color: pos.map((_, i) => (n <= COLORS.length ? COLORS[i] : "#2563eb")), line: { color: "#fff", width: 1 } },
    hovertemplate: "robot %{text}<extra></extra>", showlegend: false });
  const uniform = g.delays.every((d) => d === g.delays[0]);
  if (!labels) {
    annotations.push({ x: 0, y: 0, xref: "x", yref: "y", showarrow: false, font: { size: 12, color: "#334155" },
      text: `${n} robots, ${g.senders.length} channels<br>${g.channels ? "time-varying channels" : uniform ? `delay ${fmt(g.delays[0], 3)} s on every channel` : `delays ${fmt(Math.min(...g.delays), 3)}–${fmt(Math.max(...g.delays), 3)} s`}` });
  }
  const axis = { visible: false, range: [-1.3, 1.3], fixedrange: true };
  return Plotly.react("plot-network", traces, baseLayout({
    margin: { l: 8, r: 8, t: 8, b: 8 }, showlegend: false, annotations,
    xaxis: axis, yaxis: { ...axis, scaleanchor: "x" },
  }), { ...CONFIG, displayModeBar: false });
}

function drawRobots() {
  const canvas = $("robots-canvas");
  if (!S.sim) return;
  const f = S.sim.frames;
  const k = Math.min(S.frame, f.t.length - 1);
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  canvas.width = w * dpr; canvas.height = h * dpr;
  const ctx = canvas.getContext("2d");
  ctx.scale(dpr, dpr);
  ctx.clearRect(0, 0, w, h);
  const n = f.points.length;
  const spacing = w / n;
  // a robot's reach: the pendulum's length, or an arm's links end to end
  const L = Math.min(h * 0.62, spacing * (n <= 6 ? 1.6 : 0.95));
  const top = 26;
  ctx.font = `12px ${FONT}`;
  ctx.textAlign = "center";
  f.points.forEach((frames, i) => {
    const px = spacing * (i + 0.5);
    ctx.strokeStyle = "#e2e8f0"; ctx.setLineDash([3, 4]); ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(px, top); ctx.lineTo(px, top + L); ctx.stroke();
    ctx.setLineDash([]);
    const chain = frames[k];
    if (!chain || chain.some((p) => p[0] === null || p[1] === null)) return;
    const xy = chain.map(([x, y]) => [px + L * x, top - L * y]);
    const color = COLORS[i % COLORS.length];
    ctx.strokeStyle = color; ctx.lineWidth = Math.max(2, Math.min(5, spacing / 14));
    ctx.lineJoin = "round";
    ctx.beginPath(); ctx.moveTo(xy[0][0], xy[0][1]);
    for (const [x, y] of xy.slice(1)) ctx.lineTo(x, y);
    ctx.stroke();
    ctx.fillStyle = color;
    for (const [x, y] of xy.slice(1, -1)) {  // the joints between links
      ctx.beginPath(); ctx.arc(x, y, Math.max(2, Math.min(5, spacing / 16)), 0, 2 * Math.PI); ctx.fill();
    }
    const [ex, ey] = xy[xy.length - 1];
    ctx.beginPath(); ctx.arc(ex, ey, Math.max(3, Math.min(11, spacing / 7)), 0, 2 * Math.PI); ctx.fill();
    ctx.fillStyle = "#1d2733";
    ctx.beginPath(); ctx.arc(px, top, 3, 0, 2 * Math.PI); ctx.fill();
    const q = f.q1[i][k];
    const angles = S.sim.n_joints === 1 && q !== null ? `: ${(q * 180 / Math.PI).toFixed(1)}°` : "";
    ctx.fillText(n <= 6 ? `${S.sim.robots[i] + 1}${angles}` : `${S.sim.robots[i] + 1}`, px, top - 10);
  });
  ctx.fillStyle = "#1d2733"; ctx.fillRect(0, top - 1, w, 2);
  $("anim-time").textContent = `t = ${f.t[k].toFixed(2)} s`;
}
let lastTick = null;
function togglePlay() {
  S.playing = !S.playing;
  $("play").textContent = S.playing ? "❚❚" : "▶";
  lastTick = null;
  if (S.playing) requestAnimationFrame(tick);
}
function tick(now) {
  if (!S.playing || !S.sim) return;
  const f = S.sim.frames;
  if (lastTick !== null) {
    const dtFrame = (f.t[f.t.length - 1] - f.t[0]) / Math.max(f.t.length - 1, 1);
    const speed = Math.max(1, S.sim.t_end / 10);  // the whole run in about 10 s
    const advance = Math.floor(((now - lastTick) / 1000) * speed / dtFrame);
    if (advance < 1) { requestAnimationFrame(tick); return; }
    S.frame = (S.frame + advance) % f.t.length;
  }
  lastTick = now;
  $("scrub").value = S.frame;
  drawRobots();
  requestAnimationFrame(tick);
}

function drawCards() {
  const sim = S.sim, r = S.roots, B = S.B;
  const fd = $("final-disagreement");
  fd.textContent = `${fmt(sim.final_disagreement, 4)} rad`;
  fd.dataset.value = String(sim.final_disagreement);
  $("final-sub").textContent = `at t = ${fmt(sim.t_end, 4)} s` + (B ? `; B: ${fmt(B.sim.final_disagreement, 3)}` : "");
  const cr = $("certified-rate"), rs = $("rate-sub");
  if (r && r.available) {
    cr.textContent = `${fmt(r.rate, 4)} 1/s`;
    cr.dataset.value = String(r.rate);
    rs.textContent = (r.stable ? "stable" : "unstable") + (B && B.roots && B.roots.available ? `; B: ${fmt(B.roots.rate, 3)}` : "");
    rs.className = `sub ${r.stable ? "good" : "bad"}`;
    const [re, im] = r.dominant;
    $("dominant-root").textContent = `${fmt(re, 3)} ${im === 0 ? "" : `± ${fmt(Math.abs(im), 3)}i`}`;
    $("root-sub").textContent = r.method;
    $("settling").textContent = r.settling_time === null ? "never" : `${fmt(r.settling_time, 3)} s`;
    $("settling-sub").textContent = "from the rate, near consensus";
  } else {
    cr.textContent = "–"; delete cr.dataset.value;
    rs.textContent = r ? r.message : ""; rs.className = "sub";
    $("dominant-root").textContent = "–"; $("root-sub").textContent = "";
    $("settling").textContent = "–"; $("settling-sub").textContent = "";
  }
}

async function drawSim() {
  const g = S.sim.graph;
  if ($("network").value === "edges" && !$("edges").value && g) {
    // a generated network (e.g. a seeded random digraph): show the edges it drew
    $("edges").value = g.senders.map((s, k) => `${s} ${g.receivers[k]}` +
      (g.weights.some((w) => w !== 1) ? ` ${g.weights[k]}` : "")).join("\n");
  }
  $("scrub").max = S.sim.frames.t.length - 1;
  S.frame = Math.min(S.frame, S.sim.frames.t.length - 1);
  $("scrub").value = S.frame;
  drawCards();
  drawRobots();
  await Promise.all([drawAngles(), drawDisagreement(), drawTorques(), drawNetwork()]);
}
async function drawAll() {
  if (!S.sim) return;
  await drawSim();
  await drawRoots();
}

// ---------------------------------------------------------------- start

(async function main() {
  wireControls();
  await loadStart("");
})();
