// The Nudge operator dashboard. Plain ES module, no build step.
//
// State comes from the server: one WebSocket per watched session pushes every change
// ({type: "session" | "steps" | "step" | "labels" | "belief" | "proposal" | "selection"});
// the page fetches the proposal, parts and quality only when such a message says they changed
// (no polling). Every act that moves the robot or changes data goes through REST with the
// operator token (Authorization: Bearer); reading and Stop need none. The request and
// response shapes are those of server/schemas.py (OpenAPI at /openapi.json).

const $ = (id) => document.getElementById(id);

const state = {
  config: null,
  sessionId: null,
  session: null,
  proposal: null,
  selected: null,
  labels: {},
  parts: [],
  steps: [],
  label: 0,
  ws: null,
  qualityTimer: null,
};

// ------------------------------------------------------------------------------ REST

function token() {
  return $("token").value.trim();
}

async function api(method, path, body) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const t = token();
  if (t) headers["Authorization"] = `Bearer ${t}`;
  const res = await fetch(path, {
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
    throw new Error(`${method} ${path}: ${res.status} ${typeof msg === "string" ? msg : JSON.stringify(msg)}`);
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
    sessionId, session: null, proposal: null, selected: null, labels: {}, parts: [], steps: [], objects: null,
  });
  renderSteps();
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
  if (state.config && state.config.viser_url) {
    api("PUT", "/api/viewer", { session_id: sessionId }).catch(() => {});
  }
  refreshParts();
  scheduleQuality();
  // a fresh session's robot starts, and its first proposal is computed, on first request
  api("GET", `/api/sessions/${sessionId}/proposal`).then(
    (p) => {
      if (state.sessionId === sessionId && (!state.proposal || state.proposal.made_at_step <= p.made_at_step)) {
        state.proposal = p;
        renderProposal();
      }
    },
    (err) => state.sessionId === sessionId && showError(err),
  );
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
      break;
    case "labels":
      state.labels = msg.labels || {};
      $("object-label").textContent = msg.object || "none";
      refreshParts();
      scheduleQuality();
      break;
    case "belief":
      refreshParts();
      break;
    case "proposal":
      state.proposal = msg.proposal;
      renderProposal();
      break;
    case "selection":
      if (msg.parts) selectMany(msg.parts);
      else select(msg.part, true);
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
  state.session = s;
  const recognition = !!s && s.kind === "recognition";
  $("visual-prior-form").hidden = recognition;
  $("session-prior").textContent = s && s.visual_prior ? describePrior(s.visual_prior) : "blind (no visual prior)";
  $("turn-form").hidden = !recognition;
  $("object-form").hidden = !recognition;
  $("override").hidden = recognition;
  $("rescan").hidden = recognition;
  $("palette").hidden = recognition;
  $("selection").hidden = recognition;
  $("quality-title").textContent = recognition ? "Recognition per iteration" : "Quality per push";
  if (recognition && s.robot_started && !state.objects && !state.objectsLoading) loadObjects();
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
}

// ------------------------------------------------------------------------- proposal

function renderProposal() {
  const p = state.proposal;
  const body = $("proposal-body");
  const canAct = p && p.status === "open";
  $("approve").disabled = !canAct;
  $("reject").disabled = !canAct;
  if (!p) {
    body.textContent = state.session && state.session.status === "thinking" ? "thinking..." : "no proposal";
    return;
  }
  const what = (c) =>
    c.viewpoint ? `turn to ${c.viewpoint[0].toFixed(0)}&deg;, ${c.viewpoint[1].toFixed(0)}&deg;` : `part ${c.part}`;
  const alts = p.alternatives.map((a) => `<li>${what(a)}: ${a.gain.toFixed(3)}</li>`).join("");
  const target = p.target.viewpoint
    ? `turn to <b id="proposal-part">${p.target.viewpoint[0].toFixed(1)}&deg;, ${p.target.viewpoint[1].toFixed(1)}&deg;</b>`
    : `push part <b id="proposal-part">${p.target.part}</b>`;
  const esc = (t) => String(t).replace(/[&<>"]/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[ch]);
  const failed = (p.failed || [])
    .map((f) => `<li>${what(f.target)}: ${esc(f.reason || "failed")}</li>`)
    .join("");
  body.innerHTML =
    `<div class="target">${target} ` +
    `&middot; gain <b>${p.target.gain.toFixed(3)}</b> nats</div>` +
    `<div class="small">made after ${p.made_at_step} steps</div>` +
    (alts ? `<ol class="alts">${alts}</ol>` : "") +
    (failed ? `<div class="small failed" id="proposal-failed">refused or failed:<ul>${failed}</ul></div>` : "");
}

async function approve() {
  const p = state.proposal;
  if (!p) return;
  $("approve").disabled = true;
  await act(() => api("POST", `/api/sessions/${state.sessionId}/proposal/approve`, { proposal_id: p.proposal_id }));
}

async function reject() {
  const p = state.proposal;
  if (!p) return;
  await act(async () => {
    state.proposal = await api("POST", `/api/sessions/${state.sessionId}/proposal/reject`, { proposal_id: p.proposal_id });
    renderProposal();
  });
}

async function override() {
  if (state.selected === null) {
    showError("select a part first (click it in the 3-D view or in the list)");
    return;
  }
  await act(() => api("POST", `/api/sessions/${state.sessionId}/override`, { part: state.selected }));
}

async function turn() {
  const viewpoint = [Number($("turn-el").value), Number($("turn-az").value)];
  await act(() => api("POST", `/api/sessions/${state.sessionId}/override`, { viewpoint }));
}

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
  } catch {
    state.objects = null;
  } finally {
    state.objectsLoading = false;
  }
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
      $("unlabelled").textContent = String(out.unlabelled);
      renderParts();
    } catch (err) {
      showError(err);
    }
  }, 100);
}

function renderParts() {
  const box = $("parts-list");
  box.innerHTML = "";
  for (const p of state.parts) {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "part";
    b.dataset.part = String(p.id);
    if (p.id === state.selected) b.classList.add("selected");
    const label = p.label === null ? "–" : String(p.label);
    b.textContent = `${p.id}: ${label}`;
    if (p.label !== null) b.style.borderColor = colour(p.label);
    b.title = `consensus object ${p.consensus}, uncertainty ${p.uncertainty === null ? "?" : p.uncertainty.toFixed(2)}`;
    b.onclick = () => select(p.id, false);
    box.appendChild(b);
  }
}

function labelling() {
  return document.body.classList.contains("labelling");
}

async function select(part, fromView) {
  state.selected = part;
  $("selected-part").textContent = String(part);
  renderParts();
  if (labelling()) await labelPart(part, state.label);
}

async function selectMany(parts) {
  // a shift-drag rectangle in the 3-D view: the first part is the one Override pushes;
  // in label mode every enclosed part gets the current label (one request)
  state.selected = parts.length ? parts[0] : null;
  $("selected-part").textContent = parts.length ? parts.join(", ") : "none";
  renderParts();
  if (labelling() && parts.length) {
    const labels = Object.fromEntries(parts.map((p) => [String(p), state.label]));
    await act(() => api("PUT", `/api/sessions/${state.sessionId}/ground-truth`, { labels }));
  }
}

async function labelPart(part, label) {
  await act(() => api("PUT", `/api/sessions/${state.sessionId}/ground-truth`, { labels: { [String(part)]: label } }));
}

const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];

function colour(label) {
  const i = typeof label === "number" ? label : [...String(label)].reduce((a, c) => a + c.charCodeAt(0), 0);
  return PALETTE[Math.abs(i) % PALETTE.length];
}

function renderPalette() {
  const box = $("palette");
  box.innerHTML = "";
  for (let k = 0; k < 8; k++) {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "swatch" + (k === state.label ? " current" : "");
    b.dataset.label = String(k);
    b.style.background = colour(k);
    b.textContent = String(k);
    b.onclick = () => {
      state.label = k;
      document.body.classList.add("labelling");
      renderPalette();
    };
    box.appendChild(b);
  }
  const done = document.createElement("button");
  done.type = "button";
  done.id = "label-done";
  done.textContent = labelling() ? "done labelling" : "label mode";
  done.onclick = () => {
    document.body.classList.toggle("labelling");
    renderPalette();
  };
  box.appendChild(done);
}

// --------------------------------------------------------------------------- quality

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
    if (sid === state.sessionId) drawQuality(q);
  } catch (err) {
    showError(err);
  }
}

function drawQuality(q) {
  const c = $("quality-plot");
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const main = q.kind === "segmentation" ? q.fowlkes_mallows : q.true_probability;
  const series = [
    { values: main || [], colour: "#d62728", name: q.kind === "segmentation" ? "Fowlkes-Mallows" : "P(true object)" },
    { values: q.entropy || [], colour: "#1f77b4", name: q.kind === "segmentation" ? "mean uncertainty" : "entropy" },
  ];
  // entropies in nats can exceed 1: that series is scaled to its maximum (labelled so)
  const emax = Math.max(1, ...(q.entropy || []).filter((v) => v !== null));
  if (emax > 1) {
    series[1].values = series[1].values.map((v) => (v === null ? null : v / emax));
    series[1].name += ` / ${emax.toFixed(2)}`;
  }
  const n = Math.max(1, ...series.map((s) => s.values.length));
  const x = (i) => 30 + (i * (c.width - 40)) / Math.max(1, n - 1);
  const y = (v) => c.height - 20 - v * (c.height - 30);
  g.strokeStyle = "#999";
  g.beginPath();
  g.moveTo(30, y(0));
  g.lineTo(c.width - 10, y(0));
  g.moveTo(30, y(0));
  g.lineTo(30, y(1));
  g.stroke();
  g.fillStyle = "#555";
  g.font = "10px sans-serif";
  g.fillText("1", 18, y(1) + 4);
  g.fillText("0", 18, y(0) + 4);
  g.fillText("pushes", c.width - 50, c.height - 4);
  series.forEach((s, k) => {
    g.strokeStyle = s.colour;
    g.fillStyle = s.colour;
    g.beginPath();
    let started = false;
    s.values.forEach((v, i) => {
      if (v === null) return;
      const vv = Math.max(0, Math.min(1, v));
      if (!started) g.moveTo(x(i), y(vv));
      else g.lineTo(x(i), y(vv));
      started = true;
      g.fillRect(x(i) - 2, y(vv) - 2, 4, 4);
    });
    g.stroke();
    g.fillText(s.name, 40 + k * 120, 10);
  });
  const known = (main || []).filter((v) => v !== null);
  $("quality-text").textContent = known.length
    ? `${series[0].name} after ${known.length - 1} ${q.kind === "segmentation" ? "pushes" : "rotations"}: ${known[known.length - 1].toFixed(3)}`
    : q.kind === "segmentation" ? "label two parts to see quality" : "name the object to see P(true object)";
}

// --------------------------------------------------------------------------- step log

function renderSteps() {
  const ol = $("step-log");
  ol.innerHTML = "";
  for (const s of state.steps.slice(-200).reverse()) {
    const li = document.createElement("li");
    const moved = s.observed.filter((v) => v === 1).length;
    let what = s.action === null ? "rescan" : `push ${s.action}`;
    if (s.viewpoint) what = `turn to ${s.viewpoint[0].toFixed(0)}°, ${s.viewpoint[1].toFixed(0)}°, H = ${s.entropy === null ? "?" : s.entropy.toFixed(2)}`;
    li.textContent = `${what} (${s.source}) · ${moved} moved` + (s.new_parts.length ? ` · new parts ${s.new_parts.join(", ")}` : "");
    ol.appendChild(li);
  }
  if (state.sessionId) $("export").href = `/api/sessions/${state.sessionId}/log`;
}

// ------------------------------------------------------------------------------ start

async function start() {
  const params = new URLSearchParams(location.search);
  const saved = params.get("token") || localStorage.getItem("nudge-token") || "";
  $("token").value = saved;
  $("token").addEventListener("change", () => localStorage.setItem("nudge-token", token()));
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
  $("new-session").onclick = () =>
    act(async () => {
      const s = await api("POST", "/api/sessions", { kind: $("new-kind").value });
      await loadSessions(s.id);
    });
  $("approve").onclick = approve;
  $("reject").onclick = reject;
  $("override").onclick = override;
  $("stop").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/stop`));
  $("reset-stop").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/stop/reset`));
  $("step").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/step`));
  $("rescan").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/rescan`));
  $("label-from-scene").onclick = () => act(() => api("POST", `/api/sessions/${state.sessionId}/ground-truth/from-scene`));
  $("learn-prior").onclick = () => act(learnPrior);
  act(loadPrior);
  for (const r of document.querySelectorAll('input[name="mode"]')) {
    r.onchange = () => act(() => api("PUT", `/api/sessions/${state.sessionId}/mode`, { mode: r.value }));
  }
  renderPalette();
  renderProposal();
  await loadSessions(params.get("session"));
}

start().catch(showError);
