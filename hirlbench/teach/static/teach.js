// hirlbench teach: the participant's page. Talks only to the server that served it.
"use strict";

const KEYS = { q: 1, w: 4, e: 2, a: 3, s: 5, d: 0 };           // key -> action (follows the camera view)
const KEY_OF_ACTION = ["D", "Q", "E", "A", "W", "S"];           // action -> key label
const POLL_MS = 80;

const S = { study: null, runId: null, tabKey: null, state: null, shownVersion: -1, imageVersion: -1,
            image: null, busy: false, frameShownAt: 0, polling: false,
            shown: [],        // the last frames drawn: {version, at (performance.now() when drawn), move}
            flash: null };    // the move just credited: {version, until}

const $ = (id) => document.getElementById(id);

function show(section) {
  for (const id of ["consent", "intro", "practice-intro", "teach", "done", "stopped"]) $(id).hidden = id !== section;
}

// --- which move a press judges (the same rule as hirlbench/teach/credit.py) -------------------
const MAX_DELAY_S = 4.0;
function logDensity(d, m) {  // log f(d) of the log-normal delay model, up to a constant
  if (d <= 0) return -Infinity;
  const z = (Math.log(d) - Math.log(m.median_s)) / m.log_sd;
  return -Math.log(d) - 0.5 * z * z;
}
// the shown frame whose move most likely caused a press at time t (ms): the highest delay density
function creditFrame(t, model) {
  let best = null, bestLl = -Infinity;
  for (const f of S.shown) {
    const d = (t - f.at) / 1000;
    if (d <= 0 || d > MAX_DELAY_S) continue;
    const ll = logDensity(d, model);
    if (ll > bestLl) { best = f; bestLl = ll; }
  }
  return best;
}

function setError(msg) { $("error").textContent = msg || ""; }

async function api(method, path, body) {
  const headers = {};
  if (S.tabKey) headers["X-Tab-Key"] = S.tabKey;
  const opts = { method, headers };
  if (body !== undefined) { headers["Content-Type"] = "application/json"; opts.body = JSON.stringify(body); }
  const res = await fetch(path, opts);
  let data = null;
  try { data = await res.json(); } catch (e) { data = null; }
  if (!res.ok) {
    const err = new Error((data && data.error) || `request failed (${res.status})`);
    err.status = res.status;
    throw err;
  }
  return data;
}

// --- consent -------------------------------------------------------------------------------
async function init() {
  S.study = await api("GET", "/api/study");
  document.querySelectorAll(".pace").forEach((el) => { el.textContent = String(S.study.pace_s); });
  $("n-tasks").textContent = String(S.study.tasks.length);
  const past = S.study.credit === "past";
  document.querySelectorAll(".credit-past").forEach((el) => { el.hidden = !past; });
  document.querySelectorAll(".credit-next").forEach((el) => { el.hidden = past; });
  const run = new URLSearchParams(location.search).get("run");
  if (run) { await reclaim(run); return; }
  if (S.study.participant) { $("pid").value = S.study.participant; $("pid").readOnly = true; }
  if (S.study.title) { $("title").textContent = S.study.title; document.title = `${S.study.title} — hirlbench`; }
  if (S.study.consent_text) setText($("consent-text"), S.study.consent_text);
  if (S.study.instructions_text) document.querySelectorAll(".study-instructions").forEach((el) => setText(el, S.study.instructions_text));
  const issued = S.study.participant_ids === "server";
  $("pid-label").hidden = issued; $("pid").required = !issued;
  $("pid-issued").hidden = !issued;
  show("consent");
  $("resume-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    setError("");
    for (let i = 0; i < 8; i++) {  // the old page must go quiet first: a few seconds
      try {
        const r = await api("POST", "/api/resume", { participant_id: $("resume-id").value.trim() });
        S.runId = r.run_id; S.tabKey = r.tab_key; showPid(r.participant_id); setError("");
        history.replaceState(null, "", `?run=${encodeURIComponent(r.run_id)}`);
        startPolling();
        return;
      } catch (e) {
        setError(e.message);
        if (e.status !== 409) return;
        await new Promise((ok) => setTimeout(ok, 1000));
      }
    }
  });
  $("consent-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    setError("");
    if (!$("agree").checked) { setError("Please tick the consent box to take part."); return; }
    try {
      const body = issued ? { consent: true } : { participant_id: $("pid").value.trim(), consent: true };
      const r = await api("POST", "/api/runs", body);
      S.runId = r.run_id; S.tabKey = r.tab_key; showPid(r.participant_id);
      history.replaceState(null, "", `?run=${encodeURIComponent(r.run_id)}`);
      startPolling();
    } catch (e) { setError(e.message); }
  });
}

async function reclaim(run) {
  // a reload of this tab: the server hands the run over once the old page has gone quiet
  for (let i = 0; i < 6; i++) {
    try {
      const r = await api("POST", `/api/runs/${encodeURIComponent(run)}/claim`, undefined);
      S.runId = r.run_id; S.tabKey = r.tab_key; setError(""); startPolling(); return;
    } catch (e) {
      if (e.status !== 409) { setError(e.message); return; }
      setError(e.message);
      await new Promise((ok) => setTimeout(ok, 1000));
    }
  }
}

// --- polling -------------------------------------------------------------------------------
function startPolling() {
  if (S.polling) return;
  S.polling = true;
  poll();
}

async function poll() {
  try {
    const st = await api("GET", `/api/runs/${S.runId}/state`);
    S.state = st;
    if (st.participant_id && S.pid !== st.participant_id) showPid(st.participant_id);
    await render(st);
  } catch (e) {
    setError(e.message);
    if (e.status === 409 || e.status === 404) { S.polling = false; show("stopped"); $("stopped-text").textContent = e.message; return; }
  }
  setTimeout(poll, POLL_MS);
}

function taskOf(name) { return S.study.tasks.find((t) => t.name === name) || { name, instructions: "" }; }

// plain text from the study file: paragraphs at blank lines, never HTML
function setText(el, text) {
  el.replaceChildren(...text.split(/\n\s*\n/).map((para) => { const p = document.createElement("p"); p.textContent = para.trim(); return p; }));
}

function showPid(pid) {
  S.pid = pid;
  document.querySelectorAll(".pid-line").forEach((el) => {
    el.textContent = `Your participant ID: ${pid}. Note it: with it you can come back if this page closes.`;
  });
}

function plural(n, word) { return `${n} ${word}${n === 1 ? "" : "s"}`; }

function summaryTable(sessions) {
  if (!sessions.length) return "";
  const rows = sessions.map((s, i) => {
    const name = s.task;
    const outcome = s.outcome === "Done" ? `reached the target (attempt ${s.attempts})` :
      s.outcome === "Time" ? "time ran out" : (s.ended || "");
    return `<tr><td>${i + 1}. ${name}</td><td>${outcome}</td><td>${s.interventions ?? 0}</td>` +
      `<td>${s.feedback ?? 0} (${s.feedback_positive ?? 0} good)</td><td>${s.demonstrations ?? 0} (${plural(s.demo_steps ?? 0, "move")})</td></tr>`;
  }).join("");
  return `<table class="summary"><thead><tr><th>task</th><th>outcome</th><th>interventions</th>` +
    `<th>judgements</th><th>demonstrations</th></tr></thead><tbody>${rows}</tbody></table>`;
}

async function render(st) {
  if (st.phase === "ready" && S.study.practice_moves > 0 && !st.practiced && !st.sessions.length) {
    show("practice-intro");
    $("practice-n").textContent = String(S.study.practice_moves);
    return;
  }
  if (st.phase === "practice") { await renderPractice(st); return; }
  if (st.phase === "ready" || st.phase === "between") {
    show("intro");
    S.shown = [];
    const i = st.sessions.length;
    const task = taskOf(st.order[i]);
    $("intro-title").textContent = `Task ${i + 1} of ${st.order.length}: ${task.name}`;
    $("intro-text").textContent = task.instructions;
    $("calibration").textContent = st.practiced && !st.sessions.length ? (st.note || "") : "";
    $("last-summary").innerHTML = st.sessions.length ? `<h2>So far</h2>${summaryTable(st.sessions)}` : "";
    $("start-task").textContent = `Start task ${i + 1}`;
    const rest = st.break_left_s || 0;
    $("start-task").disabled = rest > 0;
    $("break").textContent = rest > 0 ? `Take a break: the next task can start in ${Math.ceil(rest)} s.` : "";
    return;
  }
  if (st.phase === "finished") {
    show("done"); $("final-summary").innerHTML = summaryTable(st.sessions);
    const end = st.end || {};
    $("end-code").hidden = !end.code; $("end-code-value").textContent = end.code || "";
    $("end-link").hidden = !end.link; $("end-link-a").href = end.link || "#"; $("end-link-a").textContent = end.link || "";
    return;
  }
  if (st.phase === "stopped") { show("stopped"); $("stopped-text").textContent = st.stop_reason || "stopped"; return; }
  show("teach");
  $("practice-controls").hidden = true;
  document.querySelector(".counters").hidden = false; $("pace").hidden = false;
  const f = st.frame;
  if (!f) {
    S.shown = [];
    $("note").textContent = "Preparing the task…";
    document.querySelectorAll("#teach .controls button").forEach((b) => { b.disabled = true; });
    return;
  }
  if (st.version !== S.imageVersion) await loadImage(st.version);
  draw(f);
  noteShown(st.version, f);
  $("later-targets").hidden = !(f.geometry && f.geometry.targets.length > 1);
  const t = taskOf(f.task);
  $("task-line").textContent = `Task ${f.task_index + 1} of ${f.n_tasks}: ${t ? t.name : f.task}`;
  const takeover = f.mode === "takeover";
  const past = f.credit === "past";
  $("mode").textContent = st.paused ? (document.hidden ? "Paused while this tab is hidden" : "Paused: this page lost contact with the study server") :
    takeover ? "You are in control: move the arm with the keys, then hand back" :
    past ? (f.feedback_left > 0 ? "Robot in control: the orange trail is the move it just made. Good or bad?" :
            "Robot in control: the orange trail is the move it just made (no judgements left).") :
    f.feedback_left > 0 ? "Robot in control: the orange arrow is its next move. Good or bad?" :
    "Robot in control: the orange arrow is its next move (no judgements left).";
  $("mode").className = "mode " + (takeover ? "you" : "robot");
  const used = Math.round(f.t_session), limit = Math.round(f.time_limit);
  $("time-left").textContent = `${clock(used)} of ${clock(limit)}`;
  $("fb-left").textContent = `${f.feedback_left} of ${f.feedback_budget}`;
  $("demo-left").textContent = `${f.demo_left} of ${f.demo_budget}`;
  $("where").textContent = `${f.episode} · ${f.step}`;
  $("where").dataset.episode = f.episode; $("where").dataset.step = f.step;
  $("watch-controls").hidden = takeover;
  $("takeover-controls").hidden = !takeover;
  const waiting = st.awaiting && !S.busy;
  $("good").disabled = $("bad").disabled = (past ? st.paused : !waiting) || f.feedback_left <= 0;
  $("takeover").disabled = !waiting || f.demo_left <= 0;
  document.querySelectorAll(".moves button, #handback").forEach((b) => { b.disabled = !waiting; });
  const frac = Math.min(1, (performance.now() - S.frameShownAt) / (f.pace_s * 1000));
  $("pace-bar").style.width = takeover || !st.awaiting ? "0" : `${(1 - frac) * 100}%`;
  $("note").textContent = st.note || "";
}

function clock(s) { return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`; }

// a frame drawn for the first time: when (this page's clock) and which move it shows
// (it also tells listeners: `teach:shown` events, which `hirlbench teach pilot` uses)
function noteShown(version, f) {
  if (version === S.shownVersion) return;
  S.shownVersion = version; S.frameShownAt = performance.now();
  document.dispatchEvent(new CustomEvent("teach:shown", { detail: { version, at: S.frameShownAt, frame: f, phase: S.state.phase } }));
  if (f.move) {
    S.shown.push({ version, at: S.frameShownAt, move: f.move });
    const keep = (S.study && S.study.hold_steps) || 8;
    while (S.shown.length > keep) S.shown.shift();
  }
}

async function renderPractice(st) {
  show("teach");
  const f = st.frame;
  $("watch-controls").hidden = true; $("takeover-controls").hidden = true;
  $("practice-controls").hidden = false;
  document.querySelector(".counters").hidden = true; $("pace").hidden = true;
  $("task-line").textContent = "Practice: press the space bar (or G) as soon as you see the arm move";
  $("mode").textContent = "Practice: nothing here is recorded as teaching";
  $("mode").className = "mode robot";
  if (!f) { $("note").textContent = "Preparing the practice…"; return; }
  if (st.version !== S.imageVersion) await loadImage(st.version);
  draw(f);
  noteShown(st.version, f);
  $("note").textContent = `Practice move ${f.index} of ${f.of}. ` + (st.note || "");
}

async function loadImage(version) {
  const res = await fetch(`/api/runs/${S.runId}/frame?v=${version}`, { headers: { "X-Tab-Key": S.tabKey } });
  if (!res.ok) return;
  const blob = await res.blob();
  const img = new Image();
  const url = URL.createObjectURL(blob);
  await new Promise((ok) => { img.onload = ok; img.onerror = ok; img.src = url; });
  if (S.image) URL.revokeObjectURL(S.image.src);
  S.image = img;
  S.imageVersion = Number(res.headers.get("X-Frame-Version") || version);
}

// --- drawing -------------------------------------------------------------------------------
function arrow(ctx, from, to, color, width, label) {
  const [x0, y0] = from, [x1, y1] = to;
  const dx = x1 - x0, dy = y1 - y0, len = Math.hypot(dx, dy) || 1;
  const ux = dx / len, uy = dy / len, L = Math.max(len, 28) * 1.6;
  const x2 = x0 + ux * L, y2 = y0 + uy * L;       // lengthened: one 5 cm cell is only ~15 px
  ctx.strokeStyle = ctx.fillStyle = color; ctx.lineWidth = width;
  ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x2, y2); ctx.stroke();
  ctx.beginPath(); ctx.moveTo(x2, y2);
  ctx.lineTo(x2 - ux * 10 - uy * 6, y2 - uy * 10 + ux * 6); ctx.lineTo(x2 - ux * 10 + uy * 6, y2 - uy * 10 - ux * 6);
  ctx.closePath(); ctx.fill();
  if (label) {
    ctx.font = "bold 13px sans-serif"; ctx.fillStyle = "#fff"; ctx.strokeStyle = color; ctx.lineWidth = 3;
    const lx = x2 + ux * 10 - 5, ly = y2 + uy * 10 + 5;
    ctx.strokeText(label, lx, ly); ctx.fillText(label, lx, ly);
  }
}

function draw(f) {
  const c = $("scene"), ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  if (S.image) ctx.drawImage(S.image, 0, 0, c.width, c.height);
  const o = f.overlay;
  if (o) {
    o.targets.forEach((p, i) => {
      const now = i === o.current_target;
      ctx.strokeStyle = now ? "#0a0" : "rgba(120,150,200,0.8)"; ctx.lineWidth = now ? 3 : 2;
      ctx.setLineDash(now ? [] : [4, 3]);
      ctx.beginPath(); ctx.arc(p[0], p[1], 10, 0, 2 * Math.PI); ctx.stroke();
      ctx.setLineDash([]);
    });
    if (f.mode === "takeover") {
      o.moves.forEach((p, a) => arrow(ctx, o.ee, p, "#1565c0", 2, KEY_OF_ACTION[a]));
    } else if (f.move) {
      if (f.move.trail) trail(ctx, f.move.trail, f.move.label === "demonstration" ? "#1565c0" : "#ef6c00");
    } else {
      arrow(ctx, o.ee, o.moves[f.learner_action], "#ef6c00", 4, null);
    }
  }
  // the move a judgement was just credited to: named on the picture for a moment
  if (S.flash && performance.now() < S.flash.until) {
    ctx.font = "bold 15px sans-serif"; ctx.fillStyle = S.flash.value > 0 ? "#2e7d32" : "#c62828";
    ctx.fillText(S.flash.text, 10, 22);
  }
  drawPlan(f);
}

function trail(ctx, t, color) {
  // the move just made: a dashed line from where the hand was, a dot where it arrived
  ctx.strokeStyle = ctx.fillStyle = color; ctx.lineWidth = 4; ctx.setLineDash([7, 4]);
  const [x0, y0] = t.from, [x1, y1] = t.to;
  const dx = x1 - x0, dy = y1 - y0, len = Math.hypot(dx, dy) || 1, L = Math.max(len, 28) * 1.6;
  ctx.beginPath(); ctx.moveTo(x1 - dx / len * L, y1 - dy / len * L); ctx.lineTo(x1, y1); ctx.stroke();
  ctx.setLineDash([]);
  ctx.beginPath(); ctx.arc(x1, y1, 6, 0, 2 * Math.PI); ctx.fill();
}

function drawPlan(f) {
  // top view of the grid, turned like the camera view: +x (key D) down-right, +y (key E) up-right
  const g = f.geometry, c = $("plan"), ctx = c.getContext("2d");
  if (!c) return;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, c.width, c.height);
  if (!g) return;
  const nx = g.hi[0] - g.lo[0] + 1, ny = g.hi[1] - g.lo[1] + 1, nz = g.hi[2] - g.lo[2] + 1;
  const k = 150 / (nx + ny);                                // cell diagonal fits the canvas
  const e = 8, fy = 8 + ny * k;                              // corner of cell (lo x, lo y)
  // cell (i, j) -> (e + (i + j) k, fy + (i - j) k), in cell units relative to lo
  ctx.setTransform(k, k, k, -k, e, fy);
  const cell = (i, j) => [i - g.lo[0], j - g.lo[1]];
  ctx.fillStyle = "#f4f4f4"; ctx.fillRect(0, 0, nx, ny);
  ctx.strokeStyle = "#d6d6d6"; ctx.lineWidth = 1 / k;
  for (let i = 0; i <= nx; i++) { ctx.beginPath(); ctx.moveTo(i, 0); ctx.lineTo(i, ny); ctx.stroke(); }
  for (let j = 0; j <= ny; j++) { ctx.beginPath(); ctx.moveTo(0, j); ctx.lineTo(nx, j); ctx.stroke(); }
  if (g.obstacle) {
    ctx.fillStyle = "#8d5a33";
    for (let i = g.obstacle.lo[0]; i <= g.obstacle.hi[0]; i++)
      for (let j = g.obstacle.lo[1]; j <= g.obstacle.hi[1]; j++) { const [u, v] = cell(i, j); ctx.fillRect(u, v, 1, 1); }
  }
  g.targets.forEach((t, n) => {
    const [u, v] = cell(t[0], t[1]);
    ctx.fillStyle = n === g.subgoal ? "#2e7d32" : "rgba(120,150,200,0.6)";
    ctx.beginPath(); ctx.arc(u + 0.5, v + 0.5, 0.35, 0, 2 * Math.PI); ctx.fill();
  });
  const [hu, hv] = cell(g.cell[0], g.cell[1]);
  ctx.strokeStyle = "#222"; ctx.lineWidth = 2 / k; ctx.strokeRect(hu + 0.1, hv + 0.1, 0.8, 0.8);
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  // height bar: the hand (outline) and the target (green)
  const bx = e + (nx + ny) * k + 14, top = 10, bh = 130, lvl = (z) => top + bh - ((z - g.lo[2] + 0.5) / nz) * bh;
  ctx.fillStyle = "#f4f4f4"; ctx.fillRect(bx, top, 12, bh);
  const tgt = g.targets[g.subgoal];
  ctx.fillStyle = "#2e7d32"; ctx.fillRect(bx, lvl(tgt[2]) - 3, 12, 6);
  ctx.strokeStyle = "#222"; ctx.lineWidth = 2; ctx.strokeRect(bx - 1, lvl(g.cell[2]) - 5, 14, 10);
  ctx.fillStyle = "#555"; ctx.font = "11px sans-serif";
  ctx.fillText("seen from above", 8, c.height - 6); ctx.fillText("height", bx - 8, c.height - 6);
}

// --- answers -------------------------------------------------------------------------------
async function judge(value) {
  const st = S.state, pressed = performance.now();
  if (!st || !st.frame) { judged(pressed, null, "nothing on screen"); return; }
  if (st.frame.credit !== "past") {
    const frame = st.version;
    const err = await send("feedback", { value, delay_s: delaySince(pressed) });
    judged(pressed, frame, err === undefined ? "not sent: the robot was not waiting" : err);
    return;
  }
  const f = creditFrame(pressed, st.delay_model);
  if (!f) { setError("No move had been made yet when you pressed."); judged(pressed, null, "no move yet"); return; }
  try {
    const r = await api("POST", `/api/runs/${S.runId}/input`,
      { kind: "feedback", value, frame: f.version, delay_s: Math.max(0.001, (pressed - f.at) / 1000) });
    setError("");
    const m = f.move;
    S.flash = { value, until: performance.now() + 1500,
                text: `${value > 0 ? "Good" : "Bad"} → move ${m.step} (${m.action_name})` };
    S.lastCredit = { frame: r.frame, move: m, pressed };
    judged(pressed, f.version, null);
  } catch (e) { setError(e.message); judged(pressed, f.version, e.message); }
}

// every judgement sent, as a `teach:judged` event: when the key went down, the frame it went to, refusal
function judged(pressed, frame, error) {
  document.dispatchEvent(new CustomEvent("teach:judged", { detail: { pressed, frame, error, confirmed: performance.now() } }));
}

function delaySince(pressed) { return Math.max(0.001, (pressed - S.frameShownAt) / 1000); }

async function practicePress() {
  const st = S.state, pressed = performance.now();
  if (!st || st.phase !== "practice" || !st.frame || !st.frame.move || st.frame.move.session_step === null) return;
  try {
    await api("POST", `/api/runs/${S.runId}/input`, { kind: "practice", frame: st.version, delay_s: delaySince(pressed) });
    setError("");
  } catch (e) { setError(e.message); }
}

// an answer to the frame on screen; resolves to null when taken, the refusal's message otherwise
// (undefined: not sent, the robot was not waiting)
async function send(kind, extra) {
  const st = S.state;
  if (!st || !st.awaiting || S.busy) return undefined;
  S.busy = true;
  try {
    await api("POST", `/api/runs/${S.runId}/input`, Object.assign({ kind, frame: st.version }, extra || {}));
    setError("");
    return null;
  } catch (e) {
    setError(e.message);
    return e.message;
  } finally {
    S.busy = false;
  }
}

function onKey(ev) {
  if ($("teach").hidden || ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const k = ev.key.toLowerCase();
  const takeover = S.state && S.state.frame && S.state.frame.mode === "takeover";
  if (S.state && S.state.phase === "practice") {
    if (k === " " || k === "g") { ev.preventDefault(); if (!ev.repeat) practicePress(); }
    return;
  }
  if (ev.repeat) { ev.preventDefault(); return; }
  if (!takeover && k === "g") judge(1);
  else if (!takeover && k === "b") judge(-1);
  else if (!takeover && k === "t") send("takeover");
  else if (takeover && k === "h") send("handback");
  else if (takeover && k in KEYS) send("move", { action: KEYS[k] });
  else return;
  ev.preventDefault();
}

$("good").addEventListener("click", () => judge(1));
$("bad").addEventListener("click", () => judge(-1));
$("practice-press").addEventListener("click", () => practicePress());
$("start-practice").addEventListener("click", async () => {
  try { setError(""); await api("POST", `/api/runs/${S.runId}/practice`, {}); } catch (e) { setError(e.message); }
});
document.addEventListener("visibilitychange", () => {
  if (S.runId) api("POST", `/api/runs/${S.runId}/visibility`, { hidden: document.hidden }).catch(() => {});
});
$("takeover").addEventListener("click", () => send("takeover"));
$("handback").addEventListener("click", () => send("handback"));
document.querySelectorAll(".moves button").forEach((b) =>
  b.addEventListener("click", () => send("move", { action: Number(b.dataset.action) })));
$("start-task").addEventListener("click", async () => {
  try { setError(""); await api("POST", `/api/runs/${S.runId}/start`, {}); } catch (e) { setError(e.message); }
});
document.addEventListener("keydown", onKey);
init().catch((e) => setError(e.message));
