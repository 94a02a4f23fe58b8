// The page of `mosculp serve`: upload, stage progress, and the three windows of MoSculp.
// All state lives in the `state` object; every change goes through the JSON API.
import { Viewer } from "/static/viewer.js";

const $ = (id) => document.getElementById(id);
const STAGES = ["track", "fit", "sculpt", "render"];
const state = { job: null, events: null, kp: null, frame: 0, img: null, drag: null,
                style: null, previewBusy: false, previewAgain: false, kpLoading: false };
let viewer = null;
window.mosculp = state;     // for the browser tests and the console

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

// ---------------------------------------------------------------- jobs and stages
async function loadJobs(selectId) {
  const { jobs } = await (await api("/api/jobs")).json();
  const sel = $("jobs");
  sel.innerHTML = "";
  for (const j of jobs) {
    const o = document.createElement("option");
    o.value = j.id;
    o.textContent = `${j.name} (${j.id}, ${j.status})`;
    sel.appendChild(o);
  }
  const id = selectId || (jobs.length ? jobs[jobs.length - 1].id : null);
  if (id) { sel.value = id; openJob(id); }
}

function openJob(id) {
  if (state.events) state.events.close();
  state.job = null; state.kp = null; state.style = null;
  showError("");
  const es = new EventSource(`/api/jobs/${id}/events`);
  state.events = es;
  es.onmessage = (ev) => onJob(JSON.parse(ev.data));
  es.onerror = () => { es.close(); };   // the stream ends when the job does
}

function onJob(job) {
  const first = !state.job || state.job.id !== job.id;
  const prevStatus = state.job ? state.job.status : null;
  state.job = job;
  const opt = [...$("jobs").options].find((o) => o.value === job.id);   // the selector follows the status
  if (opt) opt.textContent = `${job.name} (${job.id}, ${job.status})`;
  $("job-name").textContent = job.name;
  $("job-status").textContent = `: ${job.status}`;
  $("job-status").dataset.status = job.status;
  const ol = $("stages");
  ol.innerHTML = "";
  for (const s of STAGES) {
    const st = job.stages[s];
    const li = document.createElement("li");
    li.className = st.state;
    li.dataset.stage = s;
    const pct = st.total ? Math.round(100 * st.done / st.total) : (st.state === "done" ? 100 : 0);
    li.innerHTML = `<b>${s}</b> ${st.state}${st.phase ? ` (${st.phase})` : ""}<progress max="100" value="${pct}"></progress>`;
    ol.appendChild(li);
  }
  if (job.error) showError(`${job.name}: ${job.error}`);
  $("hmm-runs").textContent = job.hmm_runs;
  $("n-corrections").textContent = job.corrections;
  const idle = job.status === "done" || job.status === "failed";
  $("done").disabled = !idle || job.corrections === 0;
  renderFiles(job.files);
  const trackDone = job.stages.track.state === "done";
  if (trackDone && !state.kpLoading && (!state.kp || state.kp.hmm_runs !== job.hmm_runs)) loadKeypoints();
  if (job.status === "done" && (first || prevStatus !== "done")) {
    loadStyle();
    if (viewer) viewer.show(job.id, current3d());
  }
}

function renderFiles(files) {
  const ul = $("files");
  ul.innerHTML = "";
  for (const f of files || []) {
    const li = document.createElement("li");
    li.innerHTML = `<a href="/api/jobs/${state.job.id}/files/${f.name}" download="${f.name}">${f.name}</a> ` +
                   `(${(f.bytes / 2 ** 20).toFixed(2)} MB): ${f.what}`;
    ul.appendChild(li);
  }
}

$("upload-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const file = $("file").files[0];
  if (!file) return;
  const q = new URLSearchParams({ name: file.name, start: $("start").value || "0" });
  if ($("end").value) q.set("end", $("end").value);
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
$("jobs").addEventListener("change", () => openJob($("jobs").value));

// ---------------------------------------------------------------- 2D keypoint window
async function loadKeypoints() {
  state.kpLoading = true;
  try {
    state.kp = await (await api(`/api/jobs/${state.job.id}/keypoints`)).json();
  } catch (e) { return; }        // not ready (a corrected HMM run is under way)
  finally { state.kpLoading = false; }
  const s = $("scrub");
  s.max = state.kp.frames - 1;
  $("all-correct").disabled = false;
  $("n-corrections").textContent = Object.keys(state.kp.corrections).length;
  showFrame(Math.min(state.frame, state.kp.frames - 1));
}

function showFrame(t) {
  state.frame = t;
  $("scrub").value = t;
  $("frame-no").textContent = t;
  const img = new Image();
  img.onload = () => { if (state.frame === t) { state.img = img; drawKeypoints(); } };
  img.src = `/api/jobs/${state.job.id}/frames/${t}`;
}

function kpScale() {
  const c = $("kp-canvas");
  return c.width / state.kp.image_size[0];
}

function drawKeypoints() {
  const c = $("kp-canvas"), g = c.getContext("2d");
  const kp = state.kp;
  if (!kp || !state.img) return;
  c.height = Math.round(c.width * kp.image_size[1] / kp.image_size[0]);
  g.drawImage(state.img, 0, 0, c.width, c.height);
  const k = kpScale(), pts = kp.keypoints[state.frame];
  const corr = kp.corrections[String(state.frame)];
  g.lineWidth = 3;
  for (const [a, b] of kp.edges) {
    if (!pts[a][0] && pts[a][0] !== 0 || !pts[b][0] && pts[b][0] !== 0) continue;
    const left = kp.joints[a].startsWith("left") || kp.joints[b].startsWith("left");
    g.strokeStyle = left ? "#ff9a1f" : "#3a8dff";
    g.beginPath(); g.moveTo(pts[a][0] * k, pts[a][1] * k); g.lineTo(pts[b][0] * k, pts[b][1] * k); g.stroke();
  }
  pts.forEach((p, j) => {
    if (p[0] === null) return;
    const clamped = corr && (corr.all || (corr.joints && corr.joints[String(j)]));
    g.fillStyle = clamped ? "#2fd05a" : "#fff";
    g.beginPath(); g.arc(p[0] * k, p[1] * k, 4, 0, 2 * Math.PI); g.fill();
  });
  if (corr && corr.all) { g.fillStyle = "#2fd05a"; g.font = "bold 18px sans-serif"; g.fillText("all correct", 10, 24); }
}

$("scrub").addEventListener("input", () => showFrame(Number($("scrub").value)));

function canvasPoint(ev) {
  const c = $("kp-canvas"), r = c.getBoundingClientRect();
  return [(ev.clientX - r.left) * c.width / r.width, (ev.clientY - r.top) * c.height / r.height];
}

$("kp-canvas").addEventListener("mousedown", (ev) => {
  if (!state.kp) return;
  const [x, y] = canvasPoint(ev), k = kpScale();
  let best = -1, bestD = 12;
  state.kp.keypoints[state.frame].forEach((p, j) => {
    if (p[0] === null) return;
    const d = Math.hypot(p[0] * k - x, p[1] * k - y);
    if (d < bestD) { best = j; bestD = d; }
  });
  if (best >= 0) state.drag = best;
});
$("kp-canvas").addEventListener("mousemove", (ev) => {
  if (state.drag === null) return;
  const [x, y] = canvasPoint(ev), k = kpScale();
  state.kp.keypoints[state.frame][state.drag] = [x / k, y / k];
  drawKeypoints();
});
window.addEventListener("mouseup", async () => {
  if (state.drag === null) return;
  const j = state.drag, p = state.kp.keypoints[state.frame][j];
  state.drag = null;
  await postCorrection({ frame: state.frame, joint: j, x: p[0], y: p[1] });
});

async function postCorrection(body) {
  try {
    const r = await (await api(`/api/jobs/${state.job.id}/corrections`, { method: "POST",
                     headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) })).json();
    state.kp.corrections = r.corrections;
    const n = Object.keys(r.corrections).length;
    $("n-corrections").textContent = n;
    $("done").disabled = n === 0 || !["done", "failed"].includes(state.job.status);
    drawKeypoints();
  } catch (e) { showError(e.message); }
}

$("all-correct").addEventListener("click", () => postCorrection({ frame: state.frame, all_correct: true }));
$("done").addEventListener("click", async () => {
  try {
    $("done").disabled = true;
    await api(`/api/jobs/${state.job.id}/done`, { method: "POST" });
    openJob(state.job.id);
  } catch (e) { showError(e.message); }
});

// ---------------------------------------------------------------- 3D window
function current3d() { return document.querySelector("input[name=show3d]:checked").value; }
document.querySelectorAll("input[name=show3d]").forEach((r) =>
  r.addEventListener("change", () => { if (state.job && viewer) viewer.show(state.job.id, current3d()); }));
$("play").addEventListener("click", () => { if (viewer) $("play").textContent = viewer.togglePlay() ? "Pause" : "Play"; });
$("body-time").addEventListener("input", () => { if (viewer) viewer.seek(Number($("body-time").value) / 1000); });

// ---------------------------------------------------------------- rendering window
async function loadStyle() {
  let r;
  try { r = await (await api(`/api/jobs/${state.job.id}/style`)).json(); } catch (e) { return; }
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
  $("span-a").value = r.style.span[0]; $("span-b").value = r.style.span[1];
  $("span-a").min = $("span-b").min = r.style.span[0]; $("span-a").max = $("span-b").max = r.style.span[1];
  $("keyframes").value = r.style.keyframes; $("transparency").value = r.style.transparency;
  $("specular").checked = r.style.specular; $("background").value = r.style.background;
  document.querySelectorAll("#render-window input, #render-window select").forEach((e) => {
    e.onchange = onStyleChange; if (e.type === "range") e.oninput = () => { $(`${e.id}-v`).textContent = e.value; };
  });
  requestPreview();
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
  requestPreview();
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

async function requestPreview() {
  if (state.previewBusy) { state.previewAgain = true; return; }
  state.previewBusy = true;
  const t0 = performance.now();
  const img = $("preview");
  img.dataset.state = "loading";
  try {
    const r = await api(`/api/jobs/${state.job.id}/preview`, { method: "POST",
                        headers: { "Content-Type": "application/json" }, body: JSON.stringify(currentStyle()) });
    const blob = await r.blob();
    const url = URL.createObjectURL(blob);
    await new Promise((res) => { img.onload = res; img.src = url; });
    img.dataset.version = String(Number(img.dataset.version || 0) + 1);
    $("preview-status").textContent =
      `preview in ${((performance.now() - t0) / 1000).toFixed(2)} s (${r.headers.get("X-Preview-Engine")})`;
  } catch (e) {
    $("preview-status").textContent = e.message;
  } finally {
    img.dataset.state = "ready";
    state.previewBusy = false;
    if (state.previewAgain) { state.previewAgain = false; requestPreview(); }
  }
}

// ---------------------------------------------------------------- start
try { viewer = new Viewer($("three"), (t, playing) => { $("body-time").value = Math.round(t * 1000); },
                          (animated) => { $("play").disabled = $("body-time").disabled = !animated; }); }
catch (e) { showError(`3D viewer: ${e.message}`); }
loadJobs().catch((e) => showError(e.message));
