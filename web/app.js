// The Nudge operator's workbench. Plain ES module, no build step.
//
// State comes from the server: one WebSocket per watched session pushes every change
// ({type: "session" | "steps" | "step" | "labels" | "belief" | "proposal" | "selection" |
// "audit"}); the page fetches parts, quality and the method comparison only when such a
// message says they changed (no polling). Every act that moves the robot or changes data goes
// through REST with the operator token (Authorization: Bearer); reading and Stop need none.
// The request and response shapes are those of server/schemas.py (OpenAPI at /openapi.json).
//
// The parts map is the scene from above in the robot frame: x (forward from the robot) points
// up the map, y (left) points left. A selection is a list of part ids; choosing a label gives
// it to the selection and makes it the brush ("painting"): while painting, every click or box
// is labelled at once. One labelling request is one act on the server, undone as one.

const $ = (id) => document.getElementById(id);
const SVGNS = "http://www.w3.org/2000/svg";
const MAP_W = 400;
const MAP_H = 300;
const COLOURINGS = ["labels", "consensus", "uncertainty", "pair"];

const state = {
  config: null,
  sessionId: null,
  session: null,
  proposal: null,
  selection: [], // part ids; the first is the one "Push selected part" pushes
  paint: undefined, // undefined: not painting; else the brush: a label, or null (eraser)
  labels: {},
  undo: null, // labelling acts that can be undone now (null: the server does not say)
  redo: null,
  objectLabel: null,
  parts: [],
  steps: [],
  objects: null, // recognition: the candidate objects' names
  recognition: null, // recognition belief now: {probabilities, entropy, viewpoint, knn, t}
  colouring: "labels",
  at: null, // timeline: null = live, else the step K shown
  past: null, // GET belief?at=K for state.at
  pair: null, // {part, at, values}: P(part and j in one object) for every j
  audit: [],
  mapPos: [], // [{id, u, v}] the parts drawn on the map, SVG coordinates
  ws: null,
};

// ------------------------------------------------------------------------------ REST

function token() {
  return $("token").value.trim();
}

async function api(method, path, body, query) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const t = token();
  if (t) headers["Authorization"] = `Bearer ${t}`;
  let url = path;
  if (query) {
    const q = new URLSearchParams();
    for (const [k, v] of Object.entries(query)) if (v !== undefined && v !== null) q.set(k, String(v));
    if ([...q].length) url += `?${q}`;
  }
  const res = await fetch(url, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  let data = null;
  const text = await res.text();
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = { detail: text };
    }
  }
  if (!res.ok) {
    const msg = data && data.detail ? data.detail : `${res.status}`;
    const err = new Error(`${method} ${path}: ${res.status} ${typeof msg === "string" ? msg : JSON.stringify(msg)}`);
    err.status = res.status;
    err.detail = typeof msg === "string" ? msg : JSON.stringify(msg);
    throw err;
  }
  return data;
}

function showError(err) {
  $("error").textContent = err ? String(err.message || err) : "";
}

async function act(fn) {
  showError(null);
  try {
    return await fn();
  } catch (err) {
    showError(err);
    return null;
  }
}

const esc = (t) => String(t).replace(/[&<>"]/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[ch]);
const recognition = () => !!state.session && state.session.kind === "recognition";
const sessionPath = (sid = state.sessionId) => `/api/sessions/${sid}`;

// ------------------------------------------------------------------------- sessions

async function loadSessions(preferred) {
  const list = await api("GET", "/api/sessions");
  const sel = $("session-select");
  sel.innerHTML = "";
  for (const s of list) {
    const o = document.createElement("option");
    o.value = s.id;
    o.textContent = `${s.kind} ${s.id} (${s.n_steps} steps)`;
    sel.appendChild(o);
  }
  const want = preferred || state.sessionId || (list.length ? list[list.length - 1].id : null);
  if (want && list.some((s) => s.id === want)) {
    sel.value = want;
    if (want !== state.sessionId) watch(want);
  } else if (!list.length) {
    state.sessionId = null;
    renderSession(null);
  }
}

function watch(sessionId) {
  if (state.ws) {
    state.ws.onclose = null;
    state.ws.close();
  }
  Object.assign(state, {
    sessionId, session: null, proposal: null, selection: [], paint: undefined, labels: {}, undo: null,
    redo: null, objectLabel: null, parts: [], steps: [], objects: null, recognition: null, at: null,
    past: null, pair: null, audit: [], mapPos: [], noProposal: null,
  });
  document.body.classList.remove("labelling", "past");
  const url = new URL(location.href);
  url.searchParams.set("session", sessionId);
  history.replaceState(null, "", url);
  renderSteps();
  renderAudit();
  renderLabelling();
  renderTimeline();
  const proto = location.protocol === "https:" ? "wss" : "ws";
  // with the token this page counts as an operator page (auto mode acts only while one is)
  const q = token() ? `?token=${encodeURIComponent(token())}` : "";
  const ws = new WebSocket(`${proto}://${location.host}/api/sessions/${sessionId}/events${q}`);
  state.ws = ws;
  ws.onmessage = (ev) => onEvent(JSON.parse(ev.data));
  ws.onclose = () => {
    // reconnect after a pause (the server restarted, or the network blipped)
    if (state.ws === ws) setTimeout(() => state.sessionId === sessionId && watch(sessionId), 2000);
  };
  focusViewer();
  refreshParts();
  scheduleQuality();
  loadGroundTruth();
  loadAudit();
  // a fresh session's robot starts, and its first proposal is computed, on first request
  api("GET", `/api/sessions/${sessionId}/proposal`).then(
    (p) => {
      if (state.sessionId === sessionId && (!state.proposal || state.proposal.made_at_step <= p.made_at_step)) {
        state.proposal = p;
        renderProposal();
      }
    },
    (err) => {
      if (state.sessionId !== sessionId) return;
      if (err.status === 409) {
        // nothing to propose is a state, not an error: recognised, no reachable part, ...
        state.noProposal = err.detail;
        renderProposal();
      } else showError(err);
    },
  );
}

function focusViewer() {
  // which session, and which step of it, the 3-D view shows (no `at`: live)
  if (!state.config || !state.config.viser_url || !state.sessionId) return;
  const body = { session_id: state.sessionId };
  if (state.at !== null) body.at = state.at;
  api("PUT", "/api/viewer", body).catch(() => {});
}

function onEvent(msg) {
  switch (msg.type) {
    case "session":
      renderSession(msg.session);
      break;
    case "steps":
      state.steps = msg.steps;
      renderSteps();
      break;
    case "step":
      state.steps.push(msg.step);
      renderSteps();
      refreshParts();
      scheduleQuality();
      if (recognition()) {
        adoptRecognition({ t: state.steps.filter((s) => s.viewpoint).length, ...msg.step });
      }
      break;
    case "labels":
      applyGroundTruth(msg);
      break;
    case "belief":
      if (recognition()) {
        const it = (msg.iterations || [])[0] || {};
        if (msg.objects) state.objects = msg.objects;
        adoptRecognition({ t: msg.t, ...it, knn: msg.knn !== undefined ? msg.knn : it.knn });
      } else {
        refreshParts();
        if (state.colouring === "pair" && state.at === null) loadPair();
      }
      break;
    case "proposal":
      state.proposal = msg.proposal;
      if (msg.proposal) state.noProposal = null;
      renderProposal();
      if (!msg.proposal) refreshProposal(); // ask why there is none (a 409 says)
      break;
    case "selection":
      if (msg.parts) selectParts(msg.parts, false);
      else if (msg.part !== null && msg.part !== undefined) selectParts([msg.part], false);
      break;
    case "audit":
      state.audit.push(msg.entry);
      renderAudit();
      break;
    case "deleted":
      loadSessions();
      break;
  }
}

function describePrior(p) {
  // variances (m^2) are shown as standard deviations in cm too, which people read
  const cm = (x) => (100 * Math.sqrt(x)).toFixed(1);
  const from = `from ${p.scenes} scene${p.scenes === 1 ? "" : "s"}`;
  const weight = p.weight !== undefined && p.weight !== 1 ? `, weight ${p.weight}` : "";
  if (p.clue === "shape") {
    return `shape clue: k0 ${p.k0.toFixed(3)}, nu0 ${p.nu0.toFixed(2)}, psi ${p.psi.toExponential(2)} m² (${cm(p.psi)} cm)${weight}, ${from}`;
  }
  return `sigma ${p.sigma.toExponential(2)} m² (${cm(p.sigma)} cm), v ${p.v.toExponential(2)} m² (${cm(p.v)} cm)${weight}, ${from}`;
}

function renderPrior(prior) {
  $("visual-prior").textContent = prior ? describePrior(prior) : "none learned";
}

async function loadPrior() {
  renderPrior((await api("GET", "/api/visual-prior")).prior);
}

async function learnPrior() {
  renderPrior((await api("POST", "/api/visual-prior/learn",
                         { clue: $("prior-clue").value, weigh: $("prior-weigh").checked })).prior);
}

function renderSession(s) {
  const before = state.session;
  state.session = s;
  const rec = !!s && s.kind === "recognition";
  document.body.classList.toggle("recognition", rec);
  for (const id of ["visual-prior-form", "override", "rescan", "palette", "selection", "map-tools",
                    "parts-list", "map-legend", "paint-hint", "undo", "redo", "label-from-consensus",
                    "export-ply", "compare-box", "parts-word"]) {
    $(id).hidden = rec;
  }
  $("turn-form").hidden = !rec;
  $("object-form").hidden = !rec;
  $("recognition-card").hidden = !rec;
  $("session-prior").textContent = s && s.visual_prior ? describePrior(s.visual_prior) : "blind (no visual prior)";
  $("quality-title").textContent = rec ? "Recognition per rotation" : "Quality per push";
  $("steps-word").textContent = rec ? "rotations" : "pushes";
  $("step").textContent = rec ? "Policy rotation" : "Policy push";
  $("step").title = rec ? "one rotation of the policy's own choice (auto, paused)" : "one push of the policy's own choice (auto, paused)";
  $("approve").textContent = rec ? "Approve rotation" : "Approve push";
  $("label-card").querySelector("h2").firstChild.textContent = rec ? "Ground truth " : "Labels ";
  if (rec && s.robot_started && !state.objects && !state.objectsLoading) loadObjects();
  const status = $("session-status");
  if (!s) {
    status.textContent = "no session";
    $("step-count").textContent = "0";
    $("part-count").textContent = "0";
    return;
  }
  $("step-count").textContent = String(s.n_steps);
  const opt = [...$("session-select").options].find((o) => o.value === s.id);
  if (opt) opt.textContent = `${s.kind} ${s.id} (${s.n_steps} steps)`;
  $("part-count").textContent = String(s.n_parts);
  let text = `${s.status}`;
  if (s.stopped) text = `STOPPED (${s.stop_reason || "stop"})`;
  if (s.error) text += ` · ${s.error}`;
  status.textContent = text;
  status.classList.toggle("stopped", s.stopped);
  document.body.classList.toggle("stopped", s.stopped);
  for (const r of document.querySelectorAll('input[name="mode"]')) r.checked = r.value === s.mode;
  $("step").disabled = s.mode === "manual";
  $("branch").disabled = s.source !== "robot";
  renderTimeline();
  if (!before || before.kind !== s.kind) {
    renderLabelling();
    renderSteps();
  }
  if (before && before.n_steps !== s.n_steps) scheduleCompare();
}

// ------------------------------------------------------------------------- proposal

function whatOf(c) {
  if (!c) return "nothing";
  if (c.viewpoint) return `turn to ${c.viewpoint[0].toFixed(0)}°, ${c.viewpoint[1].toFixed(0)}°`;
  return `push part ${c.part}`;
}

function renderProposal() {
  const p = state.proposal;
  const body = $("proposal-body");
  const canAct = p && p.status === "open";
  $("approve").disabled = !canAct;
  $("reject").disabled = !canAct;
  $("proposal-status").textContent = p ? p.status : "";
  $("proposal-status").className = `badge ${p ? p.status : ""}`;
  renderMap();
  if (!p) {
    body.textContent = state.session && state.session.status === "thinking" ? "thinking..."
      : state.noProposal ? state.noProposal : "no proposal";
    return;
  }
  const se = (c) => (typeof c.gain_se === "number" ? ` &plusmn; ${c.gain_se.toFixed(3)}` : "");
  const alts = p.alternatives.map((a) => `<li>${esc(whatOf(a))}: ${a.gain.toFixed(3)}${se(a)}</li>`).join("");
  // the stopping rule: no push is expected to gain more than the threshold (gain + 2 SE)
  const done = p.done && p.done.done
    ? `<div class="done" id="proposal-done">done: no push is expected to gain more than ` +
      `${p.done.threshold.toFixed(3)} nats (best ${p.done.gain.toFixed(3)} &plusmn; ${p.done.se.toFixed(3)}); ` +
      `auto mode pauses here, approving still pushes</div>`
    : "";
  const target = p.target.viewpoint
    ? `turn to <b id="proposal-part">${p.target.viewpoint[0].toFixed(1)}&deg;, ${p.target.viewpoint[1].toFixed(1)}&deg;</b>`
    : `push part <b id="proposal-part">${p.target.part}</b>`;
  const failed = (p.failed || [])
    .map((f) => `<li>${esc(whatOf(f.target))}: ${esc(f.reason || "failed")}</li>`)
    .join("");
  body.innerHTML =
    `<div class="target">${target} ` +
    `&middot; gain <b>${p.target.gain.toFixed(3)}</b>${se(p.target)} nats</div>` + done +
    `<div class="small">made after ${p.made_at_step} ${recognition() ? "rotations" : "pushes"}</div>` +
    (alts ? `<ol class="alts">${alts}</ol>` : "") +
    (failed ? `<div class="small failed" id="proposal-failed">refused or failed:<ul>${failed}</ul></div>` : "");
}

// the scenes a new segmentation session can be made on: built-in, --scene FILE, uploaded
async function loadScenes() {
  const sel = $("new-scene");
  const scenes = await api("GET", "/api/scenes");
  sel.innerHTML = `<option value="">default scene</option>`;
  for (const sc of scenes) {
    const o = document.createElement("option");
    o.value = sc.name;
    o.textContent = sc.source === "built-in" ? sc.name : `${sc.name} (${sc.source})`;
    sel.appendChild(o);
  }
}

async function refreshProposal() {
  const sid = state.sessionId;
  try {
    const p = await api("GET", `/api/sessions/${sid}/proposal`);
    if (sid === state.sessionId) {
      state.proposal = p;
      state.noProposal = null;
      renderProposal();
    }
  } catch (err) {
    // no proposal now (the error of the act that was refused stays on screen); a 409 says why
    if (sid === state.sessionId && err.status === 409) {
      state.noProposal = err.detail;
      renderProposal();
    }
  }
}

async function approve() {
  const p = state.proposal;
  if (!p || p.status !== "open") return;
  $("approve").disabled = true;
  showError(null);
  try {
    await api("POST", `/api/sessions/${state.sessionId}/proposal/approve`, { proposal_id: p.proposal_id });
  } catch (err) {
    // 409: someone else approved it first, or the state moved on; show what is open now
    showError(err);
    if (err.status === 409) refreshProposal();
    else renderProposal();
  }
}

async function reject() {
  const p = state.proposal;
  if (!p || p.status !== "open") return;
  await act(async () => {
    state.proposal = await api("POST", `/api/sessions/${state.sessionId}/proposal/reject`, { proposal_id: p.proposal_id });
    renderProposal();
  });
}

async function override() {
  if (!state.selection.length) {
    showError("select a part first (click it on the map or in the 3-D view)");
    return;
  }
  await act(() => api("POST", `/api/sessions/${state.sessionId}/override`, { part: state.selection[0] }));
}

async function turn() {
  const viewpoint = [Number($("turn-el").value), Number($("turn-az").value)];
  await act(() => api("POST", `/api/sessions/${state.sessionId}/override`, { viewpoint }));
}

async function stop() {
  await act(() => api("POST", `/api/sessions/${state.sessionId}/stop`));
}

// ---------------------------------------------------------------------- recognition

async function loadObjects() {
  // the object names are in the session's record once the object has been looked at
  state.objectsLoading = true;
  try {
    const rec = await api("GET", `/api/sessions/${state.sessionId}/log`);
    state.objects = rec.objects || null;
    const dl = $("object-names");
    dl.innerHTML = "";
    for (const name of state.objects || []) {
      const o = document.createElement("option");
      o.value = name;
      dl.appendChild(o);
    }
    const its = rec.iterations || [];
    if (!state.recognition && its.length) adoptRecognition({ t: its.length - 1, ...its[its.length - 1] });
    else renderRecognition();
  } catch {
    state.objects = null;
  } finally {
    state.objectsLoading = false;
  }
}

function adoptRecognition(b) {
  // keep the kNN guess of the belief before when this news does not carry one
  const knn = b.knn !== undefined ? b.knn : state.recognition ? state.recognition.knn : null;
  state.recognition = { ...b, knn };
  if (state.at === null) renderRecognition();
}

function renderRecognition() {
  if (!recognition()) return;
  const b = state.at !== null && state.past ? state.past : state.recognition;
  const objects = (b && b.objects) || state.objects || [];
  const probs = (b && b.probabilities) || [];
  const knn = b ? b.knn : null;
  const top = probs.length ? probs.indexOf(Math.max(...probs)) : -1;
  const box = $("prob-bars");
  box.innerHTML = "";
  objects.forEach((name, i) => {
    const p = probs[i] === undefined || probs[i] === null ? 0 : probs[i];
    const row = document.createElement("div");
    row.className = "bar-row";
    row.dataset.object = name;
    if (i === top) row.classList.add("top");
    if (name === state.objectLabel) row.classList.add("true");
    if (knn && knn.object === name) row.classList.add("knn");
    const tags = [name === state.objectLabel ? "true" : null, knn && knn.object === name ? "kNN" : null].filter(Boolean);
    row.innerHTML =
      `<span class="name" title="${esc(name)}">${esc(name)}</span>` +
      `<span class="bar"><span class="fill" style="width:${(100 * Math.max(0, Math.min(1, p))).toFixed(1)}%"></span></span>` +
      `<span class="val">${p.toFixed(2)}</span><span class="tags">${tags.map((t) => `<i>${t}</i>`).join("")}</span>`;
    box.appendChild(row);
  });
  if (!objects.length) box.textContent = "the object has not been looked at yet";
  const dist = knn && typeof knn.probability === "number" && Number.isFinite(knn.probability) ? ` (P = ${knn.probability.toFixed(2)} by the views alone)` : "";
  const verdict = knn && state.objectLabel ? (knn.object === state.objectLabel ? ", right" : ", wrong") : "";
  $("knn-guess").innerHTML = knn ? `<b>${esc(knn.object)}</b>${esc(dist + verdict)}` : "none yet";
  const n = b && b.t !== undefined && b.t !== null ? b.t : null;
  $("recognition-at").textContent = n === null ? "" : state.at !== null ? `at rotation ${n}` : `after ${n} rotation${n === 1 ? "" : "s"}`;
  $("recognition-entropy").textContent =
    b && b.entropy !== undefined && b.entropy !== null
      ? `entropy H = ${b.entropy.toFixed(3)} nats` + (b.viewpoint ? ` · viewpoint ${b.viewpoint[0].toFixed(0)}°, ${b.viewpoint[1].toFixed(0)}°` : "")
      : "";
}

async function setObject() {
  const name = $("object-name").value.trim();
  if (name) await act(() => api("PUT", `/api/sessions/${state.sessionId}/ground-truth`, { object: name }));
}

// ---------------------------------------------------------------------------- parts

let partsPending = null;

function refreshParts() {
  if (!state.sessionId || partsPending) return;
  const sid = state.sessionId;
  partsPending = setTimeout(async () => {
    partsPending = null;
    try {
      const out = await api("GET", `/api/sessions/${sid}/parts`);
      if (sid !== state.sessionId) return;
      state.parts = out.parts;
      renderLabelling();
    } catch (err) {
      showError(err);
    }
  }, 100);
}

// ------------------------------------------------------------------------ the map

const PALETTE = [
  "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
  "#393b79", "#e7ba52", "#637939", "#ad494a", "#7b4173", "#3182bd", "#e6550d", "#31a354", "#843c39", "#636363",
];

function colour(label) {
  if (label === null || label === undefined) return "#e0e0e0";
  const i = typeof label === "number" ? label : [...String(label)].reduce((a, c) => (a * 31 + c.charCodeAt(0)) | 0, 7);
  const k = Math.abs(i);
  if (k < PALETTE.length || typeof label !== "number") return PALETTE[k % PALETTE.length];
  return `hsl(${(k * 137.508) % 360}, 55%, 45%)`; // beyond the palette: the golden angle apart
}

function ramp(stops, t) {
  // t in 0..1 through colour stops [[t, [r, g, b]], ...]
  const v = Math.max(0, Math.min(1, t));
  for (let k = 1; k < stops.length; k++) {
    const [t1, c1] = stops[k];
    const [t0, c0] = stops[k - 1];
    if (v <= t1) {
      const f = (v - t0) / (t1 - t0 || 1);
      const c = c0.map((x, j) => Math.round(x + f * (c1[j] - x)));
      return `rgb(${c.join(",")})`;
    }
  }
  return `rgb(${stops[stops.length - 1][1].join(",")})`;
}
const UNCERTAINTY = [[0, [255, 255, 204]], [0.5, [253, 141, 60]], [1, [128, 0, 38]]];
const PAIR = [[0, [242, 240, 247]], [0.6, [106, 81, 163]], [1, [63, 0, 125]]];

function mapData() {
  // what the map shows: live (GET parts) or as at step K (GET belief?at=K)
  const past = state.at !== null && state.past && !recognition() ? state.past : null;
  const n = past ? (past.n_parts ?? past.centres.length) : state.parts.length;
  const out = [];
  for (let i = 0; i < n; i++) {
    const live = state.parts[i];
    out.push({
      id: i,
      centre: past ? past.centres[i] : live.centre,
      consensus: past ? past.consensus[i] : live.consensus,
      uncertainty: past ? past.uncertainty[i] : live.uncertainty,
      born: past ? !!(past.born ? past.born[i] : true) : true,
      found: past ? true : live.found,
    });
  }
  return out;
}

function labelOf(i) {
  const v = state.labels[String(i)];
  return v === undefined ? null : v;
}

function fillOf(p) {
  switch (state.colouring) {
    case "consensus":
      return p.consensus === null || p.consensus === undefined ? "#e0e0e0" : colour(p.consensus);
    case "uncertainty":
      return p.uncertainty === null || p.uncertainty === undefined ? "#e0e0e0" : ramp(UNCERTAINTY, p.uncertainty);
    case "pair": {
      const pr = state.pair && state.pair.values ? state.pair.values[p.id] : null;
      return pr === null || pr === undefined ? "#e0e0e0" : ramp(PAIR, pr);
    }
    default:
      return colour(labelOf(p.id));
  }
}

function svgEl(tag, attrs, parent) {
  const el = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v));
  if (parent) parent.appendChild(el);
  return el;
}

function mapGeometry(pts) {
  // u = -y (left is left), v = -x (forward is up), scaled alike so distances read true
  const us = pts.map((c) => -c[1]);
  const vs = pts.map((c) => -c[0]);
  const pad = 22;
  const umin = Math.min(...us), umax = Math.max(...us), vmin = Math.min(...vs), vmax = Math.max(...vs);
  const du = Math.max(umax - umin, 0.08), dv = Math.max(vmax - vmin, 0.08);
  const scale = Math.min((MAP_W - 2 * pad) / du, (MAP_H - 2 * pad - 14) / dv);
  const uc = (umin + umax) / 2, vc = (vmin + vmax) / 2;
  const toSvg = (c) => [MAP_W / 2 + (-c[1] - uc) * scale, (MAP_H - 14) / 2 + (-c[0] - vc) * scale];
  return { scale, toSvg };
}

function renderMap() {
  const layer = $("parts-map").querySelector("#map-parts");
  const overlay = $("map-overlay");
  const frame = $("map-frame");
  layer.replaceChildren();
  overlay.replaceChildren();
  frame.replaceChildren();
  state.mapPos = [];
  if (recognition()) return;
  const data = mapData().filter((p) => p.centre);
  const note = $("map-note");
  if (!data.length) {
    note.textContent = state.sessionId ? "no parts seen yet" : "no session";
    return;
  }
  note.textContent = state.at !== null ? `as at step ${state.at}` : "";
  const geo = mapGeometry(data.map((p) => p.centre));
  const xy = data.map((p) => geo.toSvg(p.centre));
  // radius: a little under half the typical spacing, so neighbours do not overlap
  const nn = xy.map((a, i) => Math.min(...xy.map((b, j) => (i === j ? Infinity : Math.hypot(a[0] - b[0], a[1] - b[1])))));
  const sorted = nn.filter(Number.isFinite).sort((a, b) => a - b);
  const median = sorted.length ? sorted[Math.floor(sorted.length / 2)] : 20;
  const close = sorted.length ? sorted[Math.floor(sorted.length / 10)] : 20;
  const r = Math.max(4, Math.min(11, 0.5 * median, 0.7 * close));
  // the frame: a 10 cm scale bar and the robot's axes
  const bar = 0.1 * geo.scale;
  svgEl("line", { x1: 10, y1: MAP_H - 8, x2: 10 + bar, y2: MAP_H - 8, class: "scale-bar" }, frame);
  svgEl("text", { x: 12 + bar, y: MAP_H - 5, class: "map-label" }, frame).textContent = "10 cm";
  svgEl("text", { x: MAP_W - 10, y: MAP_H - 5, class: "map-label", "text-anchor": "end" }, frame).textContent =
    "top view · x forward ↑ · y left ←";

  const sel = new Set(state.selection);
  const prop = state.at !== null && state.past ? state.past.proposal : state.proposal ? state.proposal.target : null;
  const showIds = data.length <= 80 && r >= 6;
  const pairRef = state.colouring === "pair" && state.pair ? state.pair.part : null;
  data.forEach((p, k) => {
    const [u, v] = xy[k];
    state.mapPos.push({ id: p.id, u, v });
    const label = labelOf(p.id);
    const g = svgEl("g", { class: "part", "data-part": p.id }, layer);
    if (label === null) g.classList.add("unlabelled");
    if (sel.has(p.id)) g.classList.add("selected");
    if (!p.born) g.classList.add("unborn");
    if (!p.found) g.classList.add("lost");
    if (prop && prop.part === p.id) g.classList.add("target");
    if (pairRef === p.id) g.classList.add("pair-ref");
    svgEl("circle", { cx: u.toFixed(1), cy: v.toFixed(1), r: (r + 3.5).toFixed(1), class: "halo" }, g);
    svgEl("circle", { cx: u.toFixed(1), cy: v.toFixed(1), r: r.toFixed(1), class: "body", fill: fillOf(p) }, g);
    if (showIds) {
      svgEl("text", { x: u.toFixed(1), y: (v + r * 0.35).toFixed(1), class: "part-id", "font-size": (r * 0.95).toFixed(1) }, g)
        .textContent = String(p.id);
    }
    const unc = p.uncertainty === null || p.uncertainty === undefined ? "?" : p.uncertainty.toFixed(2);
    const pair = state.pair && state.pair.values ? `, together with part ${state.pair.part}: ${Number(state.pair.values[p.id]).toFixed(2)}` : "";
    svgEl("title", {}, g).textContent =
      `${p.id}: ${label === null ? "–" : label}\nconsensus object ${p.consensus ?? "?"}, uncertainty ${unc}${pair}`;
  });
  if (prop && prop.plan) {
    // the planned push: from the rod's start along its direction, as far as it travels
    const s = prop.plan.start, d = prop.plan.direction, L = prop.plan.distance;
    const a = geo.toSvg(s), b = geo.toSvg([s[0] + d[0] * L, s[1] + d[1] * L, s[2]]);
    svgEl("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: "push-arrow", "marker-end": "url(#arrow-head)" }, overlay);
  }
}

function renderLegend() {
  const box = $("map-legend");
  const grad = (stops) => `linear-gradient(90deg, ${stops.map(([t, c]) => `rgb(${c.join(",")}) ${t * 100}%`).join(", ")})`;
  switch (state.colouring) {
    case "uncertainty":
      box.innerHTML = `certain <span class="ramp" style="background:${grad(UNCERTAINTY)}"></span> unsure (per-part uncertainty)`;
      break;
    case "pair":
      box.innerHTML = state.selection.length || (state.pair && state.pair.part !== undefined)
        ? `apart <span class="ramp" style="background:${grad(PAIR)}"></span> one object with part ${state.pair ? state.pair.part : state.selection[0]}`
        : "select a part: the others are coloured by the probability that both are one object";
      break;
    case "consensus":
      box.textContent = "colour: the object the robot believes each part belongs to (consensus)";
      break;
    default:
      box.innerHTML = `<span class="ring-key"></span> red ring: not labelled yet`;
  }
}

// pointer on the map: a click selects a part (shift toggles), a drag draws a box
let drag = null;

function svgPoint(evt) {
  const svg = $("parts-map");
  const pt = svg.createSVGPoint();
  pt.x = evt.clientX;
  pt.y = evt.clientY;
  return pt.matrixTransform(svg.getScreenCTM().inverse());
}

function boxOf(a, b) {
  return { x: Math.min(a.x, b.x), y: Math.min(a.y, b.y), w: Math.abs(a.x - b.x), h: Math.abs(a.y - b.y) };
}

function partsInBox(bx) {
  return state.mapPos
    .filter((p) => p.u >= bx.x && p.u <= bx.x + bx.w && p.v >= bx.y && p.v <= bx.y + bx.h)
    .map((p) => p.id);
}

function mapPointerDown(e) {
  if (e.button !== 0) return;
  const g = e.target.closest("g.part");
  drag = { start: svgPoint(e), part: g ? Number(g.dataset.part) : null, shift: e.shiftKey, moved: false };
  $("parts-map").setPointerCapture(e.pointerId);
  e.preventDefault();
}

function mapPointerMove(e) {
  if (!drag) return;
  const p = svgPoint(e);
  if (!drag.moved && Math.hypot(p.x - drag.start.x, p.y - drag.start.y) < 4) return;
  drag.moved = true;
  const bx = boxOf(drag.start, p);
  const rect = $("drag-rect");
  rect.removeAttribute("hidden");
  for (const [k, v] of Object.entries({ x: bx.x, y: bx.y, width: bx.w, height: bx.h })) rect.setAttribute(k, v.toFixed(1));
  const inside = new Set(partsInBox(bx));
  for (const g of $("map-parts").children) g.classList.toggle("preview", inside.has(Number(g.dataset.part)));
}

function mapPointerUp(e) {
  if (!drag) return;
  const d = drag;
  drag = null;
  $("drag-rect").setAttribute("hidden", "");
  if (d.moved) {
    selectParts(partsInBox(boxOf(d.start, svgPoint(e))), d.shift);
  } else if (d.part !== null) {
    if (d.shift && state.selection.includes(d.part) && !painting()) {
      state.selection = state.selection.filter((x) => x !== d.part);
      renderSelection();
    } else {
      selectParts([d.part], d.shift);
    }
  } else if (!d.shift) {
    selectParts([], false);
  }
}

// ------------------------------------------------------------------------ selection

function painting() {
  return state.paint !== undefined;
}

function selectParts(parts, add) {
  // from the map or the 3-D view: while painting, the brush labels them at once (one act)
  if (painting()) {
    if (parts.length) labelParts(parts, state.paint);
    state.selection = [];
  } else {
    state.selection = add ? [...state.selection, ...parts.filter((p) => !state.selection.includes(p))] : [...parts];
  }
  renderSelection();
  if (state.colouring === "pair") loadPair();
}

function renderSelection() {
  const s = state.selection;
  $("selected-part").textContent = !s.length
    ? "none"
    : s.length <= 12 ? s.join(", ") : `${s.slice(0, 10).join(", ")}, … (${s.length} parts)`;
  renderMap();
  renderLegend();
  renderPaintHint();
}

// -------------------------------------------------------------------------- labels

async function loadGroundTruth() {
  const sid = state.sessionId;
  try {
    const gt = await api("GET", `/api/sessions/${sid}/ground-truth`);
    if (sid === state.sessionId) applyGroundTruth(gt);
  } catch (err) {
    showError(err);
  }
}

function applyGroundTruth(gt) {
  state.labels = gt.labels || {};
  state.objectLabel = gt.object || null;
  if (gt.undo !== undefined) state.undo = gt.undo;
  if (gt.redo !== undefined) state.redo = gt.redo;
  $("object-label").textContent = state.objectLabel || "none";
  renderLabelling();
  renderRecognition();
  scheduleQuality();
  scheduleCompare();
}

async function labelParts(parts, label) {
  const labels = Object.fromEntries(parts.map((p) => [String(p), label]));
  await act(async () => applyGroundTruth(await api("PUT", `/api/sessions/${state.sessionId}/ground-truth`, { labels })));
}

function integerLabels() {
  return Object.values(state.labels).filter((v) => typeof v === "number");
}

function newObjectLabel() {
  const ints = integerLabels();
  return ints.length ? Math.max(...ints) + 1 : 0;
}

function paletteEntries() {
  // integer labels 0..max (at least 0..7, so that the digit keys always mean something),
  // then any string labels in sorted order
  const values = Object.values(state.labels);
  const strings = [...new Set(values.filter((v) => typeof v === "string"))].sort();
  const ints = integerLabels();
  const top = Math.max(7, ints.length ? Math.max(...ints) : 0);
  const out = [];
  if (!strings.length || ints.length) for (let k = 0; k <= top; k++) out.push(k);
  return out.concat(strings);
}

function chooseLabel(label) {
  // the selection gets the label (one act), and the label becomes the brush
  if (state.selection.length) labelParts(state.selection, label);
  state.paint = label;
  document.body.classList.add("labelling");
  renderLabelling();
}

function stopPainting() {
  state.paint = undefined;
  document.body.classList.remove("labelling");
  renderLabelling();
}

function nextLabel() {
  const entries = paletteEntries();
  const k = painting() ? entries.indexOf(state.paint) : -1;
  chooseLabel(entries[(k + 1) % entries.length]);
}

function renderPalette() {
  const box = $("palette");
  box.innerHTML = "";
  const counts = {};
  for (const v of Object.values(state.labels)) counts[v] = (counts[v] || 0) + 1;
  for (const k of paletteEntries()) {
    const b = document.createElement("button");
    b.type = "button";
    const n = counts[k] || 0;
    b.className = "swatch" + (painting() && k === state.paint ? " current" : "") + (n ? "" : " unused");
    b.dataset.label = String(k);
    b.style.background = colour(k);
    b.title = `label ${k}: ${n} part${n === 1 ? "" : "s"}` + (typeof k === "number" && k <= 9 ? ` (key ${k})` : "");
    b.innerHTML = `${esc(k)}<span class="count">${n}</span>`;
    b.onclick = () => chooseLabel(k);
    box.appendChild(b);
  }
  const add = document.createElement("button");
  add.type = "button";
  add.id = "label-new";
  add.className = "tool";
  add.title = "a label no part has yet (o)";
  add.textContent = `+ new object (${newObjectLabel()})`;
  add.onclick = () => chooseLabel(newObjectLabel());
  box.appendChild(add);
  const erase = document.createElement("button");
  erase.type = "button";
  erase.id = "label-erase";
  erase.className = "tool" + (painting() && state.paint === null ? " current" : "");
  erase.title = "remove the label (e)";
  erase.textContent = "eraser";
  erase.onclick = () => chooseLabel(null);
  box.appendChild(erase);
  const done = document.createElement("button");
  done.type = "button";
  done.id = "label-done";
  done.className = "tool";
  done.textContent = painting() ? "done painting" : "paint mode";
  done.title = "while painting, every click or box gets the brush's label (esc ends)";
  done.onclick = () => (painting() ? stopPainting() : chooseLabel(state.selection.length ? newObjectLabel() : 0));
  box.appendChild(done);
}

function renderPaintHint() {
  const hint = $("paint-hint");
  if (painting()) {
    hint.innerHTML = state.paint === null
      ? "<b>erasing</b>: every click or box removes labels · esc ends"
      : `<b>painting with label <span class="chip" style="background:${colour(state.paint)}">${esc(state.paint)}</span></b>: every click or box gets it · esc ends`;
  } else {
    hint.textContent = state.selection.length
      ? `${state.selection.length} selected: pick a label (0-9, o new object, e eraser)`
      : "click a part, shift-click to add, drag a box; then pick a label";
  }
}

function renderLabelling() {
  const n = state.parts.length;
  const unlabelled = state.parts.filter((p) => labelOf(p.id) === null).length;
  $("unlabelled").textContent = String(unlabelled);
  $("unlabelled").parentElement.classList.toggle("done", n > 0 && unlabelled === 0);
  const objects = new Set(Object.values(state.labels)).size;
  $("label-summary").textContent = recognition() ? "" : `${n - unlabelled}/${n} parts labelled · ${objects} object${objects === 1 ? "" : "s"}`;
  const u = state.undo, r = state.redo;
  $("undo").disabled = !u;
  $("redo").disabled = !r;
  $("undo").textContent = u ? `Undo (${u})` : "Undo";
  $("redo").textContent = r ? `Redo (${r})` : "Redo";
  if (state.sessionId) {
    $("export").href = `/api/sessions/${state.sessionId}/log`;
    $("export-ply").href = `/api/sessions/${state.sessionId}/parts.ply`;
  }
  renderPalette();
  renderPaintHint();
  renderMap();
  renderLegend();
}

async function undo() {
  await act(async () => applyGroundTruth(await api("POST", `/api/sessions/${state.sessionId}/ground-truth/undo`)));
}

async function redo() {
  await act(async () => applyGroundTruth(await api("POST", `/api/sessions/${state.sessionId}/ground-truth/redo`)));
}

async function fromConsensus() {
  await act(async () => applyGroundTruth(await api("POST", `/api/sessions/${state.sessionId}/ground-truth/from-consensus`)));
}

// ---------------------------------------------------------------------- colourings

function setColouring(c, tellViewer = false) {
  state.colouring = c;
  $("colouring").value = c;
  if (tellViewer && c !== "labels" && state.config && state.config.viser_url && state.sessionId) {
    // one choice colours both views (the 3-D view has no "labels" colouring of its own)
    const body = { session_id: state.sessionId, colouring: c };
    if (state.at !== null) body.at = state.at;
    api("PUT", "/api/viewer", body).catch(() => {});
  }
  if (c === "pair") loadPair();
  renderMap();
  renderLegend();
}

let pairSeq = 0;

async function loadPair() {
  const part = state.selection.length ? state.selection[0] : state.pair ? state.pair.part : null;
  if (part === null || part === undefined || !state.sessionId || recognition()) {
    renderLegend();
    return;
  }
  const seq = ++pairSeq;
  const at = state.at;
  try {
    const b = await api("GET", `/api/sessions/${state.sessionId}/belief`, undefined, { at: at === null ? undefined : at, part });
    if (seq !== pairSeq) return;
    state.pair = { part, at, values: b.pair };
  } catch (err) {
    if (seq === pairSeq) showError(err);
    return;
  }
  renderMap();
  renderLegend();
}

// ------------------------------------------------------------------------ timeline

function nSteps() {
  return state.session ? state.session.n_steps : 0;
}

function renderTimeline() {
  const n = nSteps();
  const slider = $("timeline");
  slider.max = String(n);
  slider.disabled = n === 0;
  if (state.at === null) slider.value = String(n);
  const word = recognition() ? (n === 1 ? "rotation" : "rotations") : n === 1 ? "push" : "pushes";
  $("timeline-at").textContent = state.at === null ? `live · ${n} ${word}` : `step ${state.at} of ${n}`;
  $("timeline-live").disabled = state.at === null;
  $("branch").textContent = state.at === null ? "branch from now" : `branch from step ${state.at}`;
  document.body.classList.toggle("past", state.at !== null);
  renderTimelineInfo();
}

function who(s) {
  return s.operator ? `${s.source}, ${s.operator}` : s.source;
}

function describeStep(s) {
  if (!s) return "";
  if (s.viewpoint) {
    const h = s.entropy === null || s.entropy === undefined ? "?" : s.entropy.toFixed(2);
    let text = `rotation to ${s.viewpoint[0].toFixed(0)}°, ${s.viewpoint[1].toFixed(0)}° (${who(s)}) · H = ${h} nats`;
    const objects = state.objects || [];
    if (s.probabilities && objects.length) {
      const k = s.probabilities.indexOf(Math.max(...s.probabilities));
      text += ` · best ${objects[k]} ${s.probabilities[k].toFixed(2)}`;
    }
    if (s.knn) text += ` · kNN ${s.knn.object}`;
    return text;
  }
  const moved = (s.observed || []).filter((v) => v === 1).length;
  const what = s.action === null ? "rescan" : `push part ${s.action}`;
  return `${what} (${who(s)}) · ${moved} moved` + (s.new_parts && s.new_parts.length ? ` · new parts ${s.new_parts.join(", ")}` : "");
}

function renderTimelineInfo() {
  const box = $("timeline-info");
  if (state.at === null) {
    box.textContent = "drag the slider to see an earlier step: its belief, its proposal and the step taken";
    return;
  }
  const b = state.past;
  if (!b) {
    box.textContent = "loading…";
    return;
  }
  const prop = b.proposal ? `proposed: ${whatOf(b.proposal)}, gain ${Number(b.proposal.gain).toFixed(3)} nats` : "no proposal";
  const step = b.step ? `taken: ${describeStep(b.step)}` : b.current ? "the current state: no step taken yet" : "no step taken";
  box.innerHTML = `<b>step ${b.t}</b> · ${esc(prop)} · ${esc(step)}`;
}

let scrubTimer = null;
let pastSeq = 0;

function scrub(k) {
  const n = nSteps();
  const K = Math.max(0, Math.min(n, k));
  if (K === n) {
    goLive();
    return;
  }
  // the past is shown by its belief: labels are not kept per step
  if (state.at === null && state.colouring === "labels" && !recognition()) {
    state.colouringLive = "labels";
    setColouring("consensus");
  }
  state.at = K;
  renderTimeline();
  if (scrubTimer) clearTimeout(scrubTimer);
  scrubTimer = setTimeout(loadPast, 120);
}

async function loadPast() {
  scrubTimer = null;
  if (state.at === null) return;
  const seq = ++pastSeq;
  const K = state.at;
  const part = state.colouring === "pair" && state.selection.length ? state.selection[0] : undefined;
  focusViewer();
  try {
    const b = await api("GET", `/api/sessions/${state.sessionId}/belief`, undefined, { at: K, part });
    if (seq !== pastSeq || state.at !== K) return;
    state.past = b;
    if (part !== undefined) state.pair = { part, at: K, values: b.pair };
  } catch (err) {
    if (seq === pastSeq) showError(err);
    return;
  }
  renderTimeline();
  renderMap();
  renderRecognition();
  drawQualityAgain();
}

function goLive() {
  if (state.at !== null && state.colouringLive) setColouring(state.colouringLive);
  state.colouringLive = null;
  state.at = null;
  state.past = null;
  pastSeq++;
  focusViewer();
  renderTimeline();
  renderMap();
  renderRecognition();
  drawQualityAgain();
  if (state.colouring === "pair") loadPair();
}

async function branch() {
  const K = state.at === null ? nSteps() : state.at;
  await act(async () => {
    const s = await api("POST", `/api/sessions/${state.sessionId}/branch`, { at: K });
    await loadSessions(s.id);
  });
}

// --------------------------------------------------------------------------- plots

function fitCanvas(c) {
  // draw at the device's resolution for the size the page lays the canvas out at
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(200, c.clientWidth || 340);
  const h = Number(c.dataset.h || c.height);
  c.dataset.h = String(h);
  c.width = Math.round(w * dpr);
  c.height = Math.round(h * dpr);
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { g, w, h };
}

function plotSeries(c, series, xWord, n, marker) {
  // lines over 0..n-1 actions on a 0..1 axis, a legend on top, a marker at step `marker`
  const { g, w, h } = fitCanvas(c);
  g.clearRect(0, 0, w, h);
  const left = 28, right = 8, top = 18, bottom = 18;
  const x = (i) => left + (i * (w - left - right)) / Math.max(1, n - 1);
  const y = (v) => h - bottom - v * (h - top - bottom);
  g.strokeStyle = "#ddd";
  g.beginPath();
  for (const v of [0.25, 0.5, 0.75, 1]) {
    g.moveTo(left, y(v));
    g.lineTo(w - right, y(v));
  }
  g.stroke();
  g.strokeStyle = "#999";
  g.beginPath();
  g.moveTo(left, y(0));
  g.lineTo(w - right, y(0));
  g.moveTo(left, y(0));
  g.lineTo(left, y(1));
  g.stroke();
  g.fillStyle = "#555";
  g.font = "10px system-ui, sans-serif";
  g.fillText("1", 16, y(1) + 4);
  g.fillText("0", 16, y(0) + 4);
  g.textAlign = "center";
  g.fillText("0", x(0), h - 5);
  if (n > 1) g.fillText(String(n - 1), x(n - 1) - 3, h - 5);
  g.fillText(`${xWord} →`, (left + w - right) / 2, h - 5);
  g.textAlign = "left";
  if (marker !== null && marker !== undefined && marker < n) {
    g.strokeStyle = "#f9a825";
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(x(marker), y(0));
    g.lineTo(x(marker), y(1));
    g.stroke();
    g.lineWidth = 1;
  }
  let lx = left + 4;
  for (const s of series) {
    g.strokeStyle = s.colour;
    g.fillStyle = s.colour;
    g.lineWidth = 1.5;
    g.beginPath();
    let started = false;
    s.values.forEach((v, i) => {
      if (v === null || v === undefined) {
        started = false;
        return;
      }
      const vv = Math.max(0, Math.min(1, v));
      if (!started) g.moveTo(x(i), y(vv));
      else g.lineTo(x(i), y(vv));
      started = true;
    });
    g.stroke();
    s.values.forEach((v, i) => {
      if (v === null || v === undefined) return;
      g.fillRect(x(i) - 2, y(Math.max(0, Math.min(1, v))) - 2, 4, 4);
    });
    g.fillRect(lx, 5, 10, 3);
    g.fillStyle = "#333";
    g.fillText(s.name, lx + 13, 10);
    lx += 13 + g.measureText(s.name).width + 12;
  }
  g.lineWidth = 1;
}

function scheduleQuality() {
  if (state.qualityTimer) clearTimeout(state.qualityTimer);
  state.qualityTimer = setTimeout(loadQuality, 300);
}

async function loadQuality() {
  state.qualityTimer = null;
  if (!state.sessionId) return;
  const sid = state.sessionId;
  try {
    const q = await api("GET", `/api/sessions/${sid}/quality`);
    if (sid === state.sessionId) {
      state.quality = q;
      drawQuality(q);
    }
  } catch (err) {
    showError(err);
  }
}

function drawQualityAgain() {
  if (state.quality) drawQuality(state.quality);
  if (state.compare) drawCompare(state.compare);
}

function drawQuality(q) {
  const seg = q.kind === "segmentation";
  const main = seg ? q.fowlkes_mallows : q.true_probability;
  const series = [
    { values: main || [], colour: "#d62728", name: seg ? "Fowlkes-Mallows" : "P(true object)" },
    { values: q.entropy || [], colour: "#1f77b4", name: seg ? "mean uncertainty" : "entropy" },
  ];
  // entropies in nats can exceed 1: that series is scaled to its maximum (labelled so)
  const emax = Math.max(1, ...(q.entropy || []).filter((v) => v !== null));
  if (emax > 1) {
    series[1].values = series[1].values.map((v) => (v === null ? null : v / emax));
    series[1].name += ` / ${emax.toFixed(2)}`;
  }
  const n = Math.max(1, ...series.map((s) => s.values.length));
  plotSeries($("quality-plot"), series, seg ? "pushes" : "rotations", n, state.at);
  const known = (main || []).filter((v) => v !== null);
  $("quality-text").textContent = known.length
    ? `${series[0].name} after ${known.length - 1} ${seg ? "pushes" : "rotations"}: ${known[known.length - 1].toFixed(3)}`
    : seg ? "label two parts to see quality" : "name the object to see P(true object)";
}

let compareTimer = null;
let compareBusy = false;

function scheduleCompare() {
  if (recognition() || !state.sessionId) return;
  if (compareTimer) clearTimeout(compareTimer);
  compareTimer = setTimeout(loadCompare, 700);
}

async function loadCompare() {
  compareTimer = null;
  if (compareBusy) {
    scheduleCompare();
    return;
  }
  const sid = state.sessionId;
  if (Object.keys(state.labels).length < 2) {
    state.compare = null;
    drawCompare(null);
    return;
  }
  compareBusy = true;
  try {
    const c = await api("GET", `/api/sessions/${sid}/compare`);
    if (sid === state.sessionId) {
      state.compare = c;
      drawCompare(c);
    }
  } catch (err) {
    $("compare-text").textContent = `comparison unavailable: ${err.message}`;
  } finally {
    compareBusy = false;
  }
}

const METHODS = [
  ["gibbs", "#d62728", "Gibbs (this robot)"],
  ["pairwise", "#1f77b4", "pairwise"],
  ["rigid", "#2ca02c", "rigid"],
];

function drawCompare(c) {
  const canvas = $("compare-plot");
  if (!c) {
    canvas.hidden = true;
    $("compare-text").textContent = "label two parts to compare the methods";
    return;
  }
  canvas.hidden = false;
  const series = METHODS.filter(([k]) => c.methods[k]).map(([k, col, name]) => ({ values: c.methods[k], colour: col, name }));
  const n = Math.max(1, c.steps.length);
  plotSeries(canvas, series, "pushes", n, state.at);
  const last = series.map((s) => {
    const known = s.values.filter((v) => v !== null);
    return `${s.name} ${known.length ? known[known.length - 1].toFixed(3) : "–"}`;
  });
  $("compare-text").textContent = `after ${n - 1} pushes, ${c.labelled} labelled parts: ${last.join(" · ")}`;
}

// --------------------------------------------------------------------------- step log

function renderSteps() {
  const ol = $("step-log");
  ol.innerHTML = "";
  const steps = state.steps.slice(-200);
  for (const s of steps.reverse()) {
    const li = document.createElement("li");
    li.textContent = describeStep(s);
    li.dataset.t = String(s.t);
    li.title = "show this step on the timeline";
    li.onclick = () => scrub(s.t);
    ol.appendChild(li);
  }
}

// ------------------------------------------------------------------------------ people

async function loadWhoami() {
  const box = $("whoami");
  if (!token()) {
    box.textContent = "watching (no token)";
    box.className = "whoami";
    return;
  }
  try {
    const me = await api("GET", "/api/whoami");
    box.textContent = `you: ${me.operator}`;
    box.className = "whoami known";
  } catch (err) {
    box.textContent = err.status === 401 || err.status === 403 ? "token refused" : "operator (unnamed)";
    box.className = "whoami refused";
  }
}

async function loadAudit() {
  const sid = state.sessionId;
  try {
    const entries = await api("GET", `/api/sessions/${sid}/audit`);
    if (sid !== state.sessionId) return;
    // entries the WebSocket brought while this was on its way are kept, once
    const seen = new Set(entries.map((e) => `${e.at}|${e.operator}|${e.act}`));
    state.audit = entries.concat(state.audit.filter((e) => !seen.has(`${e.at}|${e.operator}|${e.act}`)));
    renderAudit();
  } catch (err) {
    $("audit").innerHTML = `<li class="small">no audit trail: ${esc(err.message)}</li>`;
  }
}

function clock(t) {
  return new Date(t * 1000).toLocaleTimeString([], { hour12: false });
}

function refused(e) {
  return !!e.detail && typeof e.detail === "object" && e.detail.refused !== undefined;
}

function describeAct(e) {
  let d = "";
  const detail = e.detail;
  if (refused(e)) {
    d = `refused (${detail.refused}): ${detail.reason || ""}`;
  } else if (detail !== null && detail !== undefined && detail !== "") {
    d = typeof detail === "string" ? detail : JSON.stringify(detail);
  }
  if (d.length > 90) d = `${d.slice(0, 87)}…`;
  return `${e.act}` + (e.proposal_id ? ` ${e.proposal_id.slice(0, 8)}` : "") + (d ? ` · ${d}` : "");
}

function renderAudit() {
  const ol = $("audit");
  ol.innerHTML = "";
  for (const e of state.audit.slice(-200).reverse()) {
    const li = document.createElement("li");
    li.dataset.act = e.act;
    if (refused(e)) li.classList.add("refused");
    li.innerHTML = `<span class="when">${clock(e.at)}</span> <b class="who">${esc(e.operator ?? "?")}</b> ${esc(describeAct(e))}`;
    ol.appendChild(li);
  }
  // who did the last act that took effect (a refused one is in the list, marked)
  const last = [...state.audit].reverse().find((e) => !refused(e));
  $("last-act").innerHTML = last
    ? `last act: <b>${esc(last.operator ?? "?")}</b> ${esc(last.act)} at ${clock(last.at)}`
    : "no act yet";
}

// --------------------------------------------------------------------------- keyboard

function typing(t) {
  if (!t || !t.tagName) return false;
  if (t.isContentEditable || t.tagName === "TEXTAREA" || t.tagName === "SELECT") return true;
  return t.tagName === "INPUT" && !["range", "checkbox", "radio", "button"].includes(t.type);
}

function onKey(e) {
  if (typing(e.target) || !state.sessionId) return;
  const k = e.key.length === 1 ? e.key.toLowerCase() : e.key;
  const ctrl = e.ctrlKey || e.metaKey;
  const run = (fn) => {
    e.preventDefault();
    fn();
  };
  if (ctrl) {
    if (k === "z") run(e.shiftKey ? redo : undo);
    else if (k === "y") run(redo);
    return;
  }
  if (e.altKey) return;
  if (k === " ") {
    // space would also press the focused button: take the focus away first
    if (document.activeElement && document.activeElement.blur) document.activeElement.blur();
    run(stop);
    return;
  }
  if (/^[0-9]$/.test(k) && !recognition()) {
    const entries = paletteEntries();
    const label = typeof entries[0] === "number" ? Number(k) : entries[Number(k)];
    if (label !== undefined) run(() => chooseLabel(label));
    return;
  }
  const keys = {
    a: () => !$("approve").disabled && approve(),
    r: () => !$("reject").disabled && reject(),
    s: stop,
    u: undo,
    y: redo,
    n: () => !recognition() && nextLabel(),
    o: () => !recognition() && chooseLabel(newObjectLabel()),
    e: () => !recognition() && chooseLabel(null),
    c: () => setColouring(COLOURINGS[(COLOURINGS.indexOf(state.colouring) + 1) % COLOURINGS.length], true),
    "[": () => scrub((state.at === null ? nSteps() : state.at) - 1),
    "]": () => state.at !== null && scrub(state.at + 1),
    l: goLive,
    Escape: () => (painting() ? stopPainting() : selectParts([], false)),
  };
  if (keys[k]) run(keys[k]);
}

// ------------------------------------------------------------------------------ start

async function start() {
  const params = new URLSearchParams(location.search);
  const saved = params.get("token") || localStorage.getItem("nudge-token") || "";
  $("token").value = saved;
  $("token").addEventListener("change", () => {
    localStorage.setItem("nudge-token", token());
    loadWhoami();
    if (state.sessionId) watch(state.sessionId);
  });
  if (params.get("token")) localStorage.setItem("nudge-token", saved);

  state.config = await api("GET", "/api/config");
  if (state.config.viser_url) {
    // the 3-D view is served by viser on its own port, on the host the page came from
    const u = new URL(state.config.viser_url);
    u.hostname = location.hostname;
    $("view3d").src = u.toString();
  } else {
    $("view3d").hidden = true;
    $("view-off").hidden = false;
  }
  for (const kind of state.config.kinds) {
    if (kind === "segmentation") continue;
    const o = document.createElement("option");
    o.value = kind;
    o.textContent = kind;
    $("new-kind").appendChild(o);
  }
  $("turn").onclick = turn;
  $("set-object").onclick = setObject;
  $("session-select").onchange = (e) => watch(e.target.value);
  await loadScenes();
  $("new-kind").onchange = () => { $("new-scene").hidden = $("new-kind").value !== "segmentation"; };
  $("new-session").onclick = () =>
    act(async () => {
      const body = { kind: $("new-kind").value };
      if (body.kind === "segmentation" && $("new-scene").value) body.scene = $("new-scene").value;
      const s = await api("POST", "/api/sessions", body);
      await loadSessions(s.id);
    });
  $("approve").onclick = approve;
  $("reject").onclick = reject;
  $("override").onclick = override;
  $("stop").onclick = stop;
  $("reset-stop").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/stop/reset`));
  $("step").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/step`));
  $("rescan").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/rescan`));
  $("label-from-scene").onclick = () => act(async () => applyGroundTruth(await api("POST", `/api/sessions/${state.sessionId}/ground-truth/from-scene`)));
  $("label-from-consensus").onclick = fromConsensus;
  $("undo").onclick = undo;
  $("redo").onclick = redo;
  $("learn-prior").onclick = () => act(learnPrior);
  $("colouring").onchange = (e) => setColouring(e.target.value, true);
  $("timeline").oninput = (e) => scrub(Number(e.target.value));
  $("timeline-live").onclick = goLive;
  $("branch").onclick = branch;
  $("error").onclick = () => showError(null);
  const map = $("parts-map");
  map.addEventListener("pointerdown", mapPointerDown);
  map.addEventListener("pointermove", mapPointerMove);
  map.addEventListener("pointerup", mapPointerUp);
  map.addEventListener("pointercancel", () => {
    drag = null;
    $("drag-rect").setAttribute("hidden", "");
  });
  document.addEventListener("keydown", onKey);
  window.addEventListener("resize", drawQualityAgain);
  act(loadPrior);
  loadWhoami();
  renderLabelling();
  renderProposal();
  await loadSessions(params.get("session"));
}

start().catch(showError);
