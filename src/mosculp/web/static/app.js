// The page of `mosculp serve`: what works and how long it takes, upload, the job list, stage
// progress with time left, and the three windows of MoSculp.
// All state lives in the `state` object; every change goes through the JSON API. `state.view`
// counts the jobs opened: a reply that arrives for a job no longer shown is dropped.
import { Viewer } from "/static/viewer.js";

const $ = (id) => document.getElementById(id);
const STAGES = ["track", "fit", "sculpt", "render", "print"];
const STAGE_NAMES = { track: "finding the person", fit: "fitting the body", sculpt: "carving the sculpture",
                      render: "rendering", print: "making the print files" };
const PHASE_NAMES = { detect: "looking at each frame", hmm: "smoothing the joints over time",
                      overlay: "drawing the joints", "fit stage 1": "placing the body",
                      "fit stage 2": "following the motion", "sculpt: union": "joining the poses",
                      "sculpt: display": "smoothing the surface", "render: still": "the still",
                      "render: video": "the growing video", "render: scene": "the synthetic scene",
                      "render: turntable": "the turntable", "print: simplify and check": "simplifying and checking" };
const STATE_WORDS = { pending: "waiting", running: "working", done: "done", failed: "failed" };
const JOINT_R = 7, GRAB_R = 16;       // CSS px: a joint's drawn radius, and how near a press grabs it
const ASSUMED_FPS = 30;               // a browser does not tell a video's frame rate
const state = { job: null, jobs: [], view: 0, events: null, kp: null, frame: 0, img: null, drag: null,
                hover: null, undo: [], style: null, goodStyle: null, previewBusy: false, previewAgain: false,
                kpLoading: false, seen: {}, dropped: 0, shown: [], estimate: null };
let viewer = null;
window.mosculp = state;     // for the browser tests and the console
state.JOINT_R = JOINT_R; state.GRAB_R = GRAB_R;

function showError(msg) {
  const e = $("error");
  e.textContent = msg || "";
  e.hidden = !msg;
}

async function api(path, opts = {}) {
  const r = await fetch(path, opts);
  if (!r.ok) {
    let msg = `${r.status} ${r.statusText}`;
    try { msg = (await r.json()).error || msg; } catch (_) {}
    throw new Error(msg);
  }
  return r;
}

const postJson = (path, body) => api(path, { method: "POST", headers: { "Content-Type": "application/json" },
                                             body: JSON.stringify(body) });

function fmtSeconds(s) {
  if (!(s >= 0)) return "?";
  if (s < 90) return `${Math.max(5, Math.round(s / 5) * 5)} s`;
  return s < 5400 ? `${Math.round(s / 60)} min` : `${(s / 3600).toFixed(1)} h`;
}

const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);

// ---------------------------------------------------------------- first screen: estimates
async function estimateRows() {
  const body = $("estimate-table").tBodies[0];
  body.innerHTML = "";
  for (const secs of [3, 10, 30]) {
    const frames = secs * ASSUMED_FPS;
    const e = await (await api(`/api/jobs/estimate?frames=${frames}`)).json();
    state.estimate = e;
    const tr = document.createElement("tr");
    tr.innerHTML = `<td>${secs} s</td><td>${frames}</td><td>${fmtSeconds(e.total)}</td>`;
    body.appendChild(tr);
  }
  $("estimate-basis").textContent = `Times ${state.estimate.basis}; a clip at ${ASSUMED_FPS} frames per second.`;
}

function pickedFrames(duration) {
  const a = Number($("start").value || 0), b = $("end").value ? Number($("end").value) : null;
  const all = Math.round(duration * ASSUMED_FPS);
  return Math.max(2, Math.min(b === null ? all : b, all || Infinity) - a);
}

async function estimatePicked() {
  const file = $("file").files[0];
  if (!file) return;
  const v = document.createElement("video");
  v.preload = "metadata";
  v.src = URL.createObjectURL(file);
  const duration = await new Promise((res) => { v.onloadedmetadata = () => res(v.duration); v.onerror = () => res(NaN); });
  URL.revokeObjectURL(v.src);
  const p = $("estimate-pick");
  if (!(duration > 0)) { p.textContent = `${file.name}: the browser cannot read its length; the job's estimate comes after the upload.`; return; }
  const frames = pickedFrames(duration);
  const e = await (await api(`/api/jobs/estimate?frames=${frames}`)).json();
  const parts = STAGES.map((s) => `${STAGE_NAMES[s]} ${fmtSeconds(e.stages[s])}`).join(", ");
  const span = $("end").value ? `${frames} frames (first frame ${$("start").value || 0} to end frame ${$("end").value})`
                              : `about ${frames} frames (at ${ASSUMED_FPS} fps)`;
  p.innerHTML = `<b>${esc(file.name)}</b>: ${duration.toFixed(1)} s, ${span} ` +
                `→ about <b id="estimate-total">${fmtSeconds(e.total)}</b> here (${parts}).`;
}

// ---------------------------------------------------------------- the job list
async function loadJobs(selectId) {
  const { jobs } = await (await api("/api/jobs")).json();
  state.jobs = jobs;
  drawJobList();
  const open = document.body.dataset.job;              // the job shown, if it is still there
  const id = selectId || (open && jobs.some((j) => j.id === open) ? open : null) ||
             (jobs.length ? jobs[jobs.length - 1].id : null);
  if (id && (id !== open || selectId)) openJob(id);
  if (!id) closeJob();
  clearTimeout(state.pollTimer);                     // the list follows jobs other than the one shown
  if (jobs.some((j) => j.status === "queued" || j.status === "running"))
    state.pollTimer = setTimeout(() => loadJobs().catch(() => {}), 5000);
}

function jobLabel(j) {
  const when = new Date(j.created * 1000).toLocaleString([], { month: "short", day: "numeric", hour: "2-digit", minute: "2-digit" });
  return `${j.name} · ${when} · ${j.status}`;
}

function drawJobList() {
  const sel = $("jobs"), body = $("job-list").tBodies[0];
  sel.innerHTML = ""; body.innerHTML = "";
  $("no-jobs").hidden = state.jobs.length > 0;
  $("job-list").hidden = sel.parentElement.hidden = state.jobs.length === 0;
  $("intro").classList.toggle("compact", state.jobs.length > 0);
  for (const j of [...state.jobs].reverse()) {
    const o = document.createElement("option");
    o.value = j.id; o.textContent = jobLabel(j);
    sel.appendChild(o);
    const tr = document.createElement("tr");
    tr.dataset.job = j.id; tr.dataset.status = j.status;
    const active = j.status === "queued" || j.status === "running";
    tr.innerHTML = `<td>${esc(j.name)}</td><td>${esc(new Date(j.created * 1000).toLocaleString())}</td>` +
      `<td>${j.options.frames}</td><td class="st">${j.status}</td><td><button class="open">open</button> ` +
      (j.status === "failed" ? `<button class="retry">retry</button> ` : "") +
      (active ? "" : `<button class="delete">delete</button>`) + "</td>";
    tr.querySelector(".open").onclick = () => { sel.value = j.id; openJob(j.id); };
    if (tr.querySelector(".retry")) tr.querySelector(".retry").onclick = () => retryJob(j.id);
    if (tr.querySelector(".delete")) tr.querySelector(".delete").onclick = (ev) => deleteJob(j.id, ev.target);
    body.appendChild(tr);
  }
  if (state.job) { sel.value = state.job.id; markOpen(); }
}

function markOpen() {
  document.querySelectorAll("#job-list tr[data-job]").forEach((tr) =>
    tr.classList.toggle("open", !!state.job && tr.dataset.job === state.job.id));
}

async function retryJob(id) {
  try {
    await api(`/api/jobs/${id}/retry`, { method: "POST" });
    state.seen[id] = {};
    await loadJobs(id);
  } catch (e) { showError(e.message); }
}

async function deleteJob(id, button) {
  if (button.dataset.armed !== "1") {             // a second click deletes: nothing is lost by a slip
    button.dataset.armed = "1"; button.textContent = "delete: sure?";
    setTimeout(() => { button.dataset.armed = ""; button.textContent = "delete"; }, 4000);
    return;
  }
  try {
    await api(`/api/jobs/${id}`, { method: "DELETE" });
    if (state.job && state.job.id === id) closeJob();
    await loadJobs();
  } catch (e) { showError(e.message); }
}

$("jobs").addEventListener("change", () => openJob($("jobs").value));

// ---------------------------------------------------------------- one job: stages and time left
function closeJob() {
  if (state.events) state.events.close();
  state.view++;
  state.job = null; state.kp = null; state.style = null; state.img = null; state.undo = [];
  document.body.dataset.job = "";
  $("preview").hidden = true; $("preview-empty").hidden = false;
}

function openJob(id, keepWindows = false) {
  if (state.events) state.events.close();
  const same = state.job && state.job.id === id;
  state.view++;
  if (!(same && keepWindows)) {                       // Done keeps the windows: old results until new ones
    state.job = null; state.kp = null; state.style = null; state.goodStyle = null; state.img = null; state.undo = [];
    state.depth = null; $("unsure-bar").innerHTML = ""; $("unsure").querySelector("tbody").innerHTML = "";
    $("preview").hidden = true; $("preview-empty").hidden = false; $("preview-status").textContent = "";
    $("parts").querySelectorAll("label").forEach((l) => l.remove());
    $("lights").querySelectorAll("label").forEach((l) => l.remove());
    $("undo").disabled = true;
  }
  document.body.dataset.job = id;
  showError("");
  const es = new EventSource(`/api/jobs/${id}/events`);
  state.events = es;
  const view = state.view;
  es.onmessage = (ev) => { if (view === state.view) onJob(JSON.parse(ev.data)); };
  es.onerror = () => { es.close(); };   // the stream ends when the job does
}

function stageClock(job) {
  // when this page first saw each stage running (the server keeps no start times)
  const seen = state.seen[job.id] || (state.seen[job.id] = {});
  const now = performance.now();
  for (const s of STAGES) {
    const st = job.stages[s].state;
    if (st === "running" && !seen[s]) seen[s] = now;
    if (st !== "running" && st !== "done") delete seen[s];
  }
  return seen;
}

function stageLeft(job, s, seen) {
  // seconds left of stage s: its measured estimate (of the HMM alone, in a re-run after Done) less
  // the time it has run so far, never under a tenth of the estimate
  const st = job.stages[s];
  const est = s === "track" && job.retrack ? job.estimate.hmm : job.estimate.stages[s];
  if (st.state === "done") return 0;
  if (st.state !== "running") return est;
  const ran = (performance.now() - seen[s]) / 1000;
  return Math.max(est - ran, 0.1 * est, 5);
}

function onJob(job) {
  const first = !state.job || state.job.id !== job.id;
  const prevStatus = state.job ? state.job.status : null;
  state.job = job;
  const row = state.jobs.find((j) => j.id === job.id);
  if (row && row.status !== job.status) { Object.assign(row, job); drawJobList(); }
  $("job-name").textContent = job.name;
  $("job-status").textContent = `: ${job.status}`;
  $("job-status").dataset.status = job.status;
  drawStages(job);
  if (job.error) showError(`${job.name}: ${job.error}`);
  $("hmm-runs").textContent = job.hmm_runs;
  $("n-corrections").textContent = job.corrections;
  drawDoneHint();
  renderFiles(job.files);
  const trackDone = job.stages.track.state === "done";
  if (trackDone && !state.kpLoading && (!state.kp || state.kp.hmm_runs !== job.hmm_runs)) loadKeypoints();
  if (job.status === "done" && (first || prevStatus !== "done")) {
    loadStyle();
    loadDepth().catch((e) => showError(e.message));
    if (viewer) viewer.show(job.id, current3d());
  }
}

function drawStages(job) {
  const seen = stageClock(job), ol = $("stages");
  ol.innerHTML = "";
  let left = 0;
  for (const s of STAGES) {
    const st = job.stages[s], li = document.createElement("li");
    li.className = st.state;
    li.dataset.stage = s;
    const pct = st.total ? Math.round(100 * st.done / st.total) : (st.state === "done" ? 100 : 0);
    const sLeft = job.status === "failed" ? 0 : stageLeft(job, s, seen);
    left += sLeft;
    const phase = st.state === "running" && st.phase ? `: ${PHASE_NAMES[st.phase] || st.phase}` +
                  (st.total ? ` ${st.done}/${st.total}` : "") : "";
    const tail = st.state === "running" ? `about ${fmtSeconds(sLeft)} left` :
                 st.state === "pending" && job.status !== "failed" ? `about ${fmtSeconds(sLeft)}` : "";
    li.innerHTML = `<b>${STAGE_NAMES[s]}</b> <span class="state">${STATE_WORDS[st.state] || st.state}${esc(phase)}</span>` +
                   `<progress max="100" value="${pct}"></progress><span class="left">${tail}</span>`;
    ol.appendChild(li);
  }
  const active = job.status === "queued" || job.status === "running";
  $("time-left").textContent = active ? `— about ${fmtSeconds(left)} left (estimated from measured times on this machine)` : "";
  $("time-left").dataset.seconds = active ? String(Math.round(left)) : "";
}

function renderFiles(files) {
  const ul = $("files");
  ul.innerHTML = "";
  for (const f of files || []) {
    const li = document.createElement("li");
    li.innerHTML = `<a href="/api/jobs/${state.job.id}/files/${f.name}" download="${f.name}">${f.name}</a> ` +
                   `(${(f.bytes / 2 ** 20).toFixed(2)} MB): ${esc(f.what)}`;
    ul.appendChild(li);
  }
  if (!ul.children.length) ul.innerHTML = "<li class=hint>The downloads appear as the stages finish.</li>";
}

function clampInt(el, lo, hi) {
  // an integer field held to [lo, hi]; empty stays empty
  if (el.value === "") return;
  const v = Math.round(Number(el.value));
  el.value = String(Math.min(hi, Math.max(lo, Number.isFinite(v) ? v : lo)));
}

$("start").addEventListener("change", () => { clampInt($("start"), 0, 1e7); estimatePicked(); });
$("end").addEventListener("change", () => { clampInt($("end"), Number($("start").value || 0) + 2, 1e7); estimatePicked(); });
$("file").addEventListener("change", () => estimatePicked().catch(() => {}));

$("upload-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const file = $("file").files[0];
  if (!file) return;
  clampInt($("start"), 0, 1e7);
  clampInt($("end"), Number($("start").value || 0) + 2, 1e7);
  const q = new URLSearchParams({ name: file.name, start: $("start").value || "0" });
  if ($("end").value) q.set("end", $("end").value);
  if ($("person-height").value) q.set("height_cm", String(Math.min(250, Math.max(50, Number($("person-height").value)))));
  showError("");
  $("upload").disabled = true;
  try {
    const job = await (await api(`/api/jobs?${q}`, { method: "POST", body: file,
                                 headers: { "Content-Type": "application/octet-stream" } })).json();
    await loadJobs(job.id);
  } catch (e) {
    showError(`upload of ${file.name}: ${e.message}`);
  } finally {
    $("upload").disabled = false;
  }
});

// ---------------------------------------------------------------- 2D keypoint window
async function loadKeypoints() {
  state.kpLoading = true;
  const view = state.view;
  let kp;
  try {
    kp = await (await api(`/api/jobs/${state.job.id}/keypoints`)).json();
  } catch (e) { return; }        // not ready (a corrected HMM run is under way)
  finally { state.kpLoading = false; }
  if (view !== state.view) return;
  if (state.kp && state.kp.hmm_runs !== kp.hmm_runs) state.undo = [];   // the corrections went into a new track
  state.kp = kp;
  const s = $("scrub");
  s.max = kp.frames - 1;
  $("all-correct").disabled = false;
  $("undo").disabled = state.undo.length === 0;
  $("n-corrections").textContent = Object.keys(kp.corrections).length;
  showFrame(Math.min(state.frame, kp.frames - 1));
}

function showFrame(t) {
  state.frame = t;
  $("scrub").value = t;
  $("frame-no").textContent = t;
  const img = new Image(), view = state.view;
  img.onload = () => { if (state.frame === t && view === state.view) { state.img = img; drawKeypoints(); } };
  img.src = `/api/jobs/${state.job.id}/frames/${t}`;
}

function kpScale() {
  const c = $("kp-canvas");
  return c.width / state.kp.image_size[0];
}

function cssToCanvas() {
  // canvas px per CSS px: the joints keep their on-screen size whatever the window's width
  const c = $("kp-canvas");
  return c.width / (c.getBoundingClientRect().width || c.width);
}

function drawKeypoints() {
  const c = $("kp-canvas"), g = c.getContext("2d");
  const kp = state.kp;
  if (!kp || !state.img) return;
  c.height = Math.round(c.width * kp.image_size[1] / kp.image_size[0]);
  g.drawImage(state.img, 0, 0, c.width, c.height);
  const k = kpScale(), f = cssToCanvas(), pts = kp.keypoints[state.frame];
  const corr = kp.corrections[String(state.frame)];
  g.lineWidth = 3 * f;
  for (const [a, b] of kp.edges) {
    if (pts[a][0] === null || pts[b][0] === null) continue;
    const left = kp.joints[a].startsWith("left") || kp.joints[b].startsWith("left");
    g.strokeStyle = left ? "#ff9a1f" : "#3a8dff";
    g.beginPath(); g.moveTo(pts[a][0] * k, pts[a][1] * k); g.lineTo(pts[b][0] * k, pts[b][1] * k); g.stroke();
  }
  pts.forEach((p, j) => {
    if (p[0] === null) return;
    const clamped = corr && (corr.all || (corr.joints && corr.joints[String(j)]));
    const hot = j === state.hover || j === state.drag;
    g.fillStyle = clamped ? "#2fd05a" : "#fff";
    g.strokeStyle = "#111"; g.lineWidth = 1.5 * f;
    g.beginPath(); g.arc(p[0] * k, p[1] * k, (hot ? JOINT_R + 2 : JOINT_R) * f, 0, 2 * Math.PI); g.fill(); g.stroke();
    if (hot) {
      g.strokeStyle = "#ffe14d"; g.lineWidth = 3 * f;
      g.beginPath(); g.arc(p[0] * k, p[1] * k, (JOINT_R + 6) * f, 0, 2 * Math.PI); g.stroke();
      g.font = `bold ${14 * f}px sans-serif`; g.fillStyle = "#ffe14d";
      g.fillText(kp.joints[j].replaceAll("_", " "), p[0] * k + (JOINT_R + 9) * f, p[1] * k - (JOINT_R + 4) * f);
    }
  });
  if (corr && corr.all) { g.fillStyle = "#2fd05a"; g.font = `bold ${18 * f}px sans-serif`; g.fillText("all correct", 10 * f, 24 * f); }
}

$("scrub").addEventListener("input", () => showFrame(Number($("scrub").value)));

function canvasPoint(ev) {
  const c = $("kp-canvas"), r = c.getBoundingClientRect();
  return [(ev.clientX - r.left) * c.width / r.width, (ev.clientY - r.top) * c.height / r.height];
}

function nearestJoint(ev) {
  // the joint within GRAB_R CSS px of the pointer, nearest first; -1 when none
  const [x, y] = canvasPoint(ev), k = kpScale();
  let best = -1, bestD = GRAB_R * cssToCanvas();
  state.kp.keypoints[state.frame].forEach((p, j) => {
    if (p[0] === null) return;
    const d = Math.hypot(p[0] * k - x, p[1] * k - y);
    if (d < bestD) { best = j; bestD = d; }
  });
  return best;
}

$("kp-canvas").addEventListener("mousedown", (ev) => {
  if (!state.kp) return;
  const j = nearestJoint(ev);
  if (j < 0) return;
  state.drag = j;
  state.dragFrom = [...state.kp.keypoints[state.frame][j]];
  $("kp-canvas").style.cursor = "grabbing";
});
$("kp-canvas").addEventListener("mousemove", (ev) => {
  if (!state.kp) return;
  if (state.drag === null) {
    const j = nearestJoint(ev);
    if (j !== state.hover) { state.hover = j < 0 ? null : j; drawKeypoints(); }
    $("kp-canvas").style.cursor = j < 0 ? "default" : "grab";
    return;
  }
  const [x, y] = canvasPoint(ev), k = kpScale();
  state.kp.keypoints[state.frame][state.drag] = [x / k, y / k];
  drawKeypoints();
});
$("kp-canvas").addEventListener("mouseleave", () => { if (state.hover !== null && state.drag === null) { state.hover = null; drawKeypoints(); } });
window.addEventListener("mouseup", async () => {
  if (state.drag === null) return;
  const j = state.drag, t = state.frame, p = state.kp.keypoints[t][j];
  const prev = state.kp.corrections[String(t)], before = prev && prev.joints ? prev.joints[String(j)] || null : null;
  state.drag = null;
  $("kp-canvas").style.cursor = "grab";
  if (Math.hypot(p[0] - state.dragFrom[0], p[1] - state.dragFrom[1]) < 0.5) { drawKeypoints(); return; }   // a click, not a move
  if (await postCorrection({ frame: t, joint: j, x: p[0], y: p[1] }))
    pushUndo({ frame: t, joint: j, before, from: state.dragFrom });
});

function pushUndo(u) {
  state.undo.push(u);
  $("undo").disabled = false;
}

async function postCorrection(body) {
  const view = state.view;
  try {
    const r = await (await postJson(`/api/jobs/${state.job.id}/corrections`, body)).json();
    if (view !== state.view) return false;
    state.kp.corrections = r.corrections;
    const n = Object.keys(r.corrections).length;
    $("n-corrections").textContent = n;
    state.job.corrections = n;
    drawDoneHint();
    drawKeypoints();
    return true;
  } catch (e) { showError(e.message); return false; }
}

async function undoLast() {
  const u = state.undo.pop();
  $("undo").disabled = state.undo.length === 0;
  if (!u) return;
  if (u.all) {
    if (!u.hadAll) await postCorrection({ frame: u.frame, unset_all: true });
  } else {
    state.kp.keypoints[u.frame][u.joint] = u.from;          // the joint back where it was drawn
    await postCorrection(u.before ? { frame: u.frame, joint: u.joint, x: u.before[0], y: u.before[1] }
                                  : { frame: u.frame, unset_joint: u.joint });
  }
  if (state.frame !== u.frame) showFrame(u.frame); else drawKeypoints();
}

$("undo").addEventListener("click", undoLast);
window.addEventListener("keydown", (ev) => {
  if ((ev.ctrlKey || ev.metaKey) && ev.key === "z" && !["INPUT", "SELECT"].includes(document.activeElement.tagName)) {
    ev.preventDefault(); undoLast();
  }
});
$("all-correct").addEventListener("click", async () => {
  const t = state.frame, c = state.kp.corrections[String(t)], hadAll = !!(c && c.all);
  if (await postCorrection({ frame: t, all_correct: true })) pushUndo({ frame: t, all: true, hadAll });
});

function drawDoneHint() {
  const job = state.job;
  if (!job) return;
  const idle = job.status === "done" || job.status === "failed";
  $("done").disabled = !idle || job.corrections === 0 || !state.kp;
  const about = fmtSeconds(job.estimate.rerun);
  $("done").textContent = `Done: re-run (about ${about})`;
  $("done-hint").textContent = job.corrections === 0 ? "" :
    `Done re-runs the smoothing of the joints over time with your ${job.corrections} corrected frame(s), then ` +
    `fitting the body, carving the sculpture and rendering: about ${about} on this machine. ` +
    "The current results and downloads stay until the new ones are ready.";
}

$("done").addEventListener("click", async () => {
  try {
    $("done").disabled = true;
    await api(`/api/jobs/${state.job.id}/done`, { method: "POST" });
    state.undo = []; $("undo").disabled = true;
    openJob(state.job.id, true);
  } catch (e) { showError(e.message); }
});

// ---------------------------------------------------------------- 3D window
function current3d() { return document.querySelector("input[name=show3d]:checked").value; }
document.querySelectorAll("input[name=show3d]").forEach((r) =>
  r.addEventListener("change", () => { if (state.job && viewer) viewer.show(state.job.id, current3d()); }));
$("play").addEventListener("click", () => { if (viewer) $("play").textContent = viewer.togglePlay() ? "Pause" : "Play"; });
$("body-time").addEventListener("input", () => { if (viewer) viewer.seek(Number($("body-time").value) / 1000); });

// limb depth: the fit's unsure stretches and the user's flips (issue 22)
const LIMB_NAMES = { "arm.L": "left arm", "arm.R": "right arm", "leg.L": "left leg", "leg.R": "right leg" };
async function loadDepth() {
  // a job opened while the request was out (a reload, another pick) drops its answer
  const job = state.job, view = state.view;
  if (!job || job.status !== "done") return;
  const d = await (await api(`/api/jobs/${job.id}/depth`)).json();
  if (view !== state.view) return;
  const body = $("unsure").querySelector("tbody");
  body.innerHTML = Object.entries(d.unsure).map(([c, runs]) =>
    `<tr data-limb="${esc(c)}"><td>${esc(LIMB_NAMES[c] || c)}</td><td>${runs.length ? runs.map(([a, b]) =>
      `<a href="#" class="unsure-run" data-limb="${esc(c)}" data-from="${a}" data-to="${b}">${a === b ? a : `${a}-${b}`}</a>`).join(", ")
      : "none"}</td></tr>`).join("");
  state.depth = { unsure: d.unsure, frames: Math.max(1, job.options.frames || 1) };
  drawFlips(d.depth_corrections);
  const last = state.depth.frames - 1;
  for (const id of ["flip-from", "flip-to"]) $(id).max = last;
  $("flip").disabled = false;
  $("move").disabled = Number($("move-cm").value) === 0;
}
const PART_NAMES = { upper: "elbow / knee", lower: "hand / foot" };
function correctionText(f) {
  // a flip, or a move (move_m: metres away from the camera, negative nearer)
  const what = f.move_m == null ? "flipped"
    : `moved ${Math.abs(Math.round(100 * f.move_m))} cm ${f.move_m > 0 ? "farther" : "nearer"}`;
  return `${LIMB_NAMES[f.limb] || f.limb} (${PART_NAMES[f.segment] || f.segment}) ${f.frames[0]}-${f.frames[1]} ${what}`;
}
function drawFlips(flips) {
  $("flips").textContent = flips.length ? flips.map(correctionText).join("; ") : "none";
  $("refit").disabled = !flips.length;
  drawDepthBar(flips);
}
function drawDepthBar(flips) {
  // the timeline: a lane per limb over the clip's frames, its unsure stretches and its flips
  if (!state.depth) return;
  const n = state.depth.frames;
  const seg = (cls, limb, a, b, tip) => `<span class="${cls}" data-limb="${esc(limb)}" data-from="${a}" data-to="${b}" ` +
    `style="left:${(100 * a / n).toFixed(3)}%;width:${(100 * (b - a + 1) / n).toFixed(3)}%" title="${esc(tip)}"></span>`;
  $("unsure-bar").innerHTML = Object.entries(state.depth.unsure).map(([c, runs]) =>
    `<div class="lane" data-limb="${esc(c)}"><b>${esc(LIMB_NAMES[c] || c)}</b><div class="track">` +
    runs.map(([a, b]) => seg("unsure-seg", c, a, b, `unsure: frames ${a}-${b}`)).join("") +
    flips.filter((f) => f.limb === c).map((f) => seg(f.move_m == null ? "flip-seg" : "move-seg", c, f.frames[0],
      f.frames[1], correctionText(f))).join("") +
    "</div></div>").join("");
}
function pickStretch(el) {
  // an unsure stretch picked (in the table or on the timeline) fills the flip form and shows its first frame
  $("flip-limb").value = el.dataset.limb; $("flip-from").value = el.dataset.from; $("flip-to").value = el.dataset.to;
  document.querySelectorAll("#unsure-bar .picked").forEach((e) => e.classList.remove("picked"));
  const bar = document.querySelector(`#unsure-bar .unsure-seg[data-limb="${el.dataset.limb}"][data-from="${el.dataset.from}"]`);
  if (bar) bar.classList.add("picked");
  const n = state.depth ? state.depth.frames : 1;
  $("body-time").value = Math.round(1000 * Number(el.dataset.from) / Math.max(1, n - 1));
  if (viewer) viewer.seek(Number($("body-time").value) / 1000);
}
$("unsure").addEventListener("click", (ev) => {
  const a = ev.target.closest(".unsure-run");
  if (!a) return;
  ev.preventDefault();
  pickStretch(a);
});
$("unsure-bar").addEventListener("click", (ev) => {
  const s = ev.target.closest(".unsure-seg, .flip-seg, .move-seg");
  if (s) pickStretch(s);
});
$("flip").addEventListener("click", async () => {
  try {
    const r = await (await postJson(`/api/jobs/${state.job.id}/depth`, { limb: $("flip-limb").value,
      segment: $("flip-segment").value, frames: [Number($("flip-from").value), Number($("flip-to").value)] })).json();
    drawFlips(r.depth_corrections);
  } catch (e) { showError(e.message); }
});
$("move-cm").addEventListener("input", () => {
  const cm = Number($("move-cm").value);
  $("move-cm-value").textContent = cm === 0 ? "(0 cm)" : `(${Math.abs(cm)} cm ${cm > 0 ? "farther" : "nearer"})`;
  $("move").disabled = cm === 0 || !state.depth || !state.job || state.job.status !== "done";   // (not during a refit)
});
$("move").addEventListener("click", async () => {
  try {
    const r = await (await postJson(`/api/jobs/${state.job.id}/depth`, { limb: $("flip-limb").value,
      segment: $("flip-segment").value, frames: [Number($("flip-from").value), Number($("flip-to").value)],
      move_m: Number($("move-cm").value) / 100 })).json();
    drawFlips(r.depth_corrections);
  } catch (e) { showError(e.message); }
});
$("refit").addEventListener("click", async () => {
  try {
    $("refit").disabled = true; $("flip").disabled = true; $("move").disabled = true;
    await api(`/api/jobs/${state.job.id}/refit`, { method: "POST" });
    openJob(state.job.id, true);
  } catch (e) { showError(e.message); }
});

// ---------------------------------------------------------------- rendering window
async function loadStyle() {
  const view = state.view;
  let r;
  try { r = await (await api(`/api/jobs/${state.job.id}/style`)).json(); } catch (e) { return; }
  if (view !== state.view) { state.dropped++; return; }
  state.style = r.style;
  const parts = $("parts");
  parts.querySelectorAll("label").forEach((l) => l.remove());
  for (const p of r.style.parts) {
    const l = document.createElement("label");
    const opts = r.materials.map((m) => `<option${m === r.style.materials[p] ? " selected" : ""}>${m}</option>`).join("");
    l.innerHTML = `<input type="checkbox" class="part" value="${p}" checked> ${p} <select class="material" data-part="${p}">${opts}</select>`;
    parts.appendChild(l);
  }
  const lights = $("lights");
  lights.querySelectorAll("label").forEach((l) => l.remove());
  for (const x of r.lights) {
    const l = document.createElement("label");
    l.innerHTML = `<input type="checkbox" class="light" value="${x}"${r.style.lights.includes(x) ? " checked" : ""}> ${x}`;
    lights.appendChild(l);
  }
  $("span-a").min = $("span-b").min = r.style.span[0]; $("span-a").max = $("span-b").max = r.style.span[1];
  setForm(state.goodStyle && state.goodStyleJob === state.job.id ? state.goodStyle : r.style);   // after Done: the style kept
  document.querySelectorAll("#render-window input, #render-window select").forEach((e) => {
    e.onchange = onStyleChange; if (e.type === "range") e.oninput = () => { $(`${e.id}-v`).textContent = e.value; };
  });
  requestPreview();
}

function setForm(st) {
  // the rendering window's fields from a style (the last one the server accepted, after a refusal)
  $("span-a").value = st.span[0]; $("span-b").value = st.span[1];
  $("keyframes").value = st.keyframes; $("keyframes-v").textContent = st.keyframes;
  $("transparency").value = st.transparency; $("transparency-v").textContent = st.transparency;
  $("specular").checked = st.specular; $("background").value = st.background;
  document.querySelectorAll("input.part").forEach((e) => { e.checked = st.parts.includes(e.value); });
  document.querySelectorAll("input.light").forEach((e) => { e.checked = st.lights.includes(e.value); });
  document.querySelectorAll("select.material").forEach((s) => { if (st.materials[s.dataset.part]) s.value = st.materials[s.dataset.part]; });
}

function onStyleChange(ev) {
  const t = ev.target;
  for (const cls of ["part", "light"]) {
    if (t.classList.contains(cls) && !t.checked && !document.querySelector(`input.${cls}:checked`)) {
      t.checked = true;
      $("preview-status").textContent = `The last ${cls === "part" ? "body part" : "light"} cannot be deselected.`;
      return;
    }
  }
  if (t.id === "span-a" || t.id === "span-b") clampSpan(t);
  requestPreview();
}

function clampSpan(changed) {
  // the span's ends held to the job's frames, whole numbers, first <= last (the other end gives way)
  const a = $("span-a"), b = $("span-b"), lo = Number(a.min), hi = Number(a.max);
  for (const el of [a, b]) {
    if (el.value === "") el.value = el === a ? lo : hi;
    clampInt(el, lo, hi);
  }
  if (Number(a.value) > Number(b.value)) (changed === a ? b : a).value = changed.value;
}

function currentStyle() {
  const materials = {};
  document.querySelectorAll("select.material").forEach((s) => { materials[s.dataset.part] = s.value; });
  return {
    parts: [...document.querySelectorAll("input.part:checked")].map((e) => e.value),
    materials,
    lights: [...document.querySelectorAll("input.light:checked")].map((e) => e.value),
    specular: $("specular").checked,
    transparency: Number($("transparency").value),
    keyframes: Number($("keyframes").value),
    background: $("background").value,
    span: [Number($("span-a").value), Number($("span-b").value)],
  };
}

function previewSpinner(on) {
  $("preview-spinner").hidden = !on;
  $("preview-empty").hidden = on || !$("preview").hidden;
  $("preview").dataset.state = on ? "loading" : "ready";
  $("preview-wait").textContent = $("preview").hidden ? "rendering the first preview: it loads the sculpture first (10-30 s)…"
                                                      : "rendering the preview…";
}

async function requestPreview() {
  if (!state.job) return;
  if (state.previewBusy) { state.previewAgain = true; previewSpinner(true); return; }
  state.previewBusy = true;
  const view = state.view, jobId = state.job.id, style = currentStyle(), t0 = performance.now();
  previewSpinner(true);
  try {
    const r = await postJson(`/api/jobs/${jobId}/preview`, style);
    const blob = await r.blob();
    if (view !== state.view) { state.dropped++; return; }       // another job is shown now
    await showPreview(blob, jobId);
    state.goodStyle = style; state.goodStyleJob = jobId;
    $("preview-status").textContent =
      `preview in ${((performance.now() - t0) / 1000).toFixed(2)} s (${r.headers.get("X-Preview-Engine")})`;
  } catch (e) {
    if (view !== state.view) { state.dropped++; return; }
    $("preview-status").textContent = `${e.message}${state.goodStyle ? ": the fields are back to the last style shown" : ""}`;
    if (state.goodStyle) setForm(state.goodStyle);                // a refused value does not stick
  } finally {
    state.previewBusy = false;
    if (state.previewAgain) { state.previewAgain = false; requestPreview(); }
    else previewSpinner(false);                              // nothing else is on its way
  }
}

async function showPreview(blob, jobId) {
  const img = $("preview"), url = URL.createObjectURL(blob), old = img.src;
  await new Promise((res) => { img.onload = res; img.onerror = res; img.src = url; });
  if (old.startsWith("blob:")) URL.revokeObjectURL(old);
  img.hidden = false; $("preview-empty").hidden = true;
  img.dataset.job = jobId;
  img.dataset.version = String(Number(img.dataset.version || 0) + 1);
  state.shown.push({ job: jobId, shownJob: state.job && state.job.id, w: img.naturalWidth, h: img.naturalHeight });
}

// ---------------------------------------------------------------- start
try { viewer = new Viewer($("three"), (t, playing) => { $("body-time").value = Math.round(t * 1000); },
                          (animated) => { $("play").disabled = $("body-time").disabled = !animated; });
      state.viewer = viewer; }
catch (e) { showError(`3D viewer: ${e.message}`); }
estimateRows().catch((e) => { $("estimate-basis").textContent = `no estimate: ${e.message}`; });
loadJobs().catch((e) => showError(e.message));
