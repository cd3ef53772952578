// The researcher's page: create a study (tasks, reference images, questionnaires), hand out
// participant links, follow progress, read the report's charts, export, replay a session.
// The study id and admin token live in the page's address (#study=...&admin=...).

import { readMeshFrame } from "./connection.js";
import { Viewer } from "./viewer.js";
import { barChart } from "./charts.js";
import { onWhite } from "./images.js";

const $ = (id) => document.getElementById(id);
const PAPER_TASKS = [
  { title: "Free design", instructions: "Design any object you like. Use every feature at least once: draw, erase, undo, generate, select parts, refine, redraw parts, outline, export." },
  { title: "Model the target", instructions: "Model a shape as close as you can to the reference image." },
];

let sayTimer = null;
// an error stays until the next message; news clears itself after a while
function say(text, error = false) {
  $("message").textContent = text;
  $("message").className = error ? "error" : "";
  clearTimeout(sayTimer);
  if (text && !error) sayTimer = setTimeout(() => say(""), 8000);
}

async function api(path, { body, raw } = {}) {
  const headers = { "Content-Type": "application/json" };
  if (admin) headers["X-Admin-Token"] = admin;
  const r = await fetch(path, { method: body ? "POST" : "GET", headers, body: body ? JSON.stringify(body) : undefined });
  if (!r.ok) {
    let message = r.statusText;
    try { message = (await r.json()).error; } catch (_) { /* not JSON */ }
    throw new Error(message);
  }
  return raw ? r.arrayBuffer() : r.json();
}

const hash = new URLSearchParams(location.hash.slice(1));
let study = hash.get("study"), admin = hash.get("admin");

// ---------------------------------------------------------------- creating

function taskEditor(task = { title: "", instructions: "" }) {
  const box = document.createElement("div");
  box.className = "task-editor";
  box.innerHTML = `<label>Task title <input type="text" name="title" required maxlength="200"></label>
    <label>Instructions <textarea name="instructions" rows="2" maxlength="4000"></textarea></label>
    <label>Reference image (optional, for target tasks) <input type="file" name="reference" accept="image/png,image/jpeg,image/webp"></label>
    <button type="button" class="remove">Remove task</button>`;
  box.querySelector("[name=title]").value = task.title;
  box.querySelector("[name=instructions]").value = task.instructions;
  box.querySelector(".remove").onclick = () => { box.remove(); $("add-task").focus(); };
  box.querySelector("[name=reference]").onchange = async (e) => {
    const file = e.target.files[0];
    if (!file) return;
    try { box.dataset.reference = await referenceImage(file); }
    catch (err) { say(`${file.name}: ${err.message}`, true); e.target.value = ""; return; }
    box.querySelector("img")?.remove();
    const img = document.createElement("img");
    img.src = box.dataset.reference;
    img.alt = "reference";
    box.append(img);
  };
  return box;
}

// A reference image as the study keeps it: as it is if it is a small PNG, JPEG or WebP file, else
// at most REFERENCE_SIDE pixels on its longer side as a JPEG on white (a participant's panel
// shows it a few hundred pixels wide). Twenty tasks' images of REFERENCE_BYTES, as base64, fit
// in the server's 8 MB a study
const REFERENCE_SIDE = 1024, REFERENCE_BYTES = 280_000, KEPT_AS_THEY_ARE = ["image/png", "image/jpeg", "image/webp"];
async function referenceImage(file) {
  const url = await new Promise((resolve, reject) => {
    const reader = new FileReader();
    reader.onload = () => resolve(reader.result);
    reader.onerror = () => reject(new Error("the file could not be read"));
    reader.readAsDataURL(file);
  });
  const image = new Image();
  image.src = url;
  try { await image.decode(); } catch (_) { throw new Error("not an image this browser can read (PNG, JPEG or WebP)"); }
  const scale = Math.min(1, REFERENCE_SIDE / Math.max(image.naturalWidth, image.naturalHeight));
  if (scale === 1 && file.size <= REFERENCE_BYTES && KEPT_AS_THEY_ARE.includes(file.type)) return url;
  const canvas = onWhite(image, image.naturalWidth, image.naturalHeight, scale);
  let shrunk;
  for (const quality of [0.9, 0.8, 0.7, 0.6, 0.5]) {   // a busy photo needs a lower quality to fit
    shrunk = canvas.toDataURL("image/jpeg", quality);
    if (shrunk.length * 0.75 <= REFERENCE_BYTES) break;
  }
  return shrunk;
}

function showCreate() {
  $("create").hidden = false;
  for (const t of PAPER_TASKS) $("tasks").append(taskEditor(t));
  $("add-task").onclick = () => $("tasks").append(taskEditor());
  $("create-form").onsubmit = async (e) => {
    e.preventDefault();
    const form = new FormData($("create-form"));
    const tasks = [...document.querySelectorAll(".task-editor")].map((b) => ({
      title: b.querySelector("[name=title]").value, instructions: b.querySelector("[name=instructions]").value,
      reference: b.dataset.reference || null }));
    try {
      const created = await api("/api/studies", { body: { name: form.get("name"), tasks, questionnaires: form.getAll("q") } });
      location.hash = `study=${created.study}&admin=${created.admin}`;
      study = created.study; admin = created.admin;
      $("create").hidden = true;
      say("Study created. Bookmark this page: its address is the key to the study.");
      await showManage();
      $("study-name").tabIndex = -1;
      $("study-name").focus();
    } catch (err) { say(err.message, true); }
  };
}

// ---------------------------------------------------------------- managing

async function showManage() {
  $("manage").hidden = false;
  const base = `/api/studies/${study}/export/`;
  for (const [id, what] of [["x-json", "study.json"], ["x-events", "events.csv"], ["x-scores", "scores.csv"], ["x-zip", "study.zip"]]) {
    $(id).href = `${base}${what}?admin=${encodeURIComponent(admin)}`;
    $(id).setAttribute("download", `${study}-${what}`);
  }
  $("add-participant").onsubmit = async (e) => {
    e.preventDefault();
    const label = new FormData($("add-participant")).get("label");
    try {
      const added = await api(`/api/studies/${study}/participants`, { body: { label } });
      $("add-participant").reset();
      say(`Added ${added.label}.`);
      await refresh();
    } catch (err) { say(err.message, true); }
  };
  await refresh();
  setInterval(() => refresh().catch((err) => {
    const text = `Could not refresh: ${err.message}`;
    if ($("message").textContent !== text) say(text, true);   // said once, not every 10 s
  }), 10000);
}

let shown = null;   // what the page shows now: a refresh that brings nothing new leaves it (and the focus) alone

async function refresh() {
  const data = await api(`/api/studies/${study}`);
  const report = await api(`/api/studies/${study}/report`);
  const seen = JSON.stringify([data, report]);
  if ($("message").textContent.startsWith("Could not refresh")) say("");   // it works again
  if (seen === shown) return;
  shown = seen;
  const focused = document.activeElement?.dataset?.replay;
  $("study-name").textContent = data.config.name;
  const rows = data.participants.map((p) => {
    const tr = document.createElement("tr");
    const link = `${location.origin}/#study=${p.token}`;
    const times = data.config.tasks.map((t) => p.task_seconds[t.id] ?? "–").join(" / ");
    // what the times leave out: a task not ended yet, marks from an older recording
    const notes = p.task_notes.map((n) => `<br><small class="muted">${escapeHtml(n)}</small>`).join("");
    tr.innerHTML = `<td>${escapeHtml(p.label)}</td><td><code>${link}</code></td><td>${p.events}</td><td>${times}${notes}</td>
      <td>${p.sus ?? "–"}</td><td>${p.tlx === null ? "–" : p.tlx.toFixed(1)}</td><td><button class="replay">replay</button></td>`;
    const replay = tr.querySelector(".replay");
    replay.dataset.replay = p.token;
    replay.setAttribute("aria-label", `Replay ${p.label}'s session`);
    replay.onclick = () => openReplay(p);
    return tr;
  });
  document.querySelector("#participants tbody").replaceChildren(...rows);
  if (focused) document.querySelector(`[data-replay="${focused}"]`)?.focus();
  const charts = $("charts");
  charts.replaceChildren(
    barChart("SUS per question (mean, sd; 1-5)", report.sus_per_question.map((s, i) => ({ label: `Q${i + 1}`, ...s })), 5),
    barChart("NASA-TLX per subscale (mean, sd; 0-100)", Object.entries(report.tlx_per_scale).map(([k, s]) => ({ label: k, ...s })), 100),
    barChart("SUS score per participant (0-100)", Object.entries(report.sus_per_participant).map(([k, v]) => ({ label: k, mean: v, sd: 0 })), 100),
    barChart("Task time (s, mean, sd)", Object.entries(report.task_seconds).map(([k, s]) => ({ label: k, ...s }))),
    barChart("Feature use (all participants)", Object.entries(report.feature_use).map(([k, v]) => ({ label: k.replace("stroke.end", "stroke"), mean: v, sd: 0 }))),
  );
}

function escapeHtml(s) { return s.replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`); }

// ---------------------------------------------------------------- replay

let viewer = null;
async function openReplay(p) {
  $("replay").hidden = false;
  $("replay-hint").textContent = `Replaying ${p.label}'s session.`;
  if (!viewer) viewer = new Viewer($("replay-viewer"), $("replay-lasso"));
  const events = await api(`/api/studies/${study}/sessions/${p.session}/events`);
  const scrub = $("scrub");
  scrub.max = Math.max(0, events.length - 1);
  scrub.value = scrub.max;
  const t0 = events.length ? events[0].mono : 0;
  let pending = null;
  const show = async () => {
    const e = events[+scrub.value];
    if (!e) {   // a participant who has done nothing yet: no sketch, no shape, not the last one's
      $("scrub-label").textContent = "no events yet";
      drawStrokes([]);
      viewer.clear();
      return;
    }
    $("scrub-label").textContent = `event ${+scrub.value + 1} of ${events.length}: ${e.kind} at ${(e.mono - t0).toFixed(1)} s`;
    scrub.setAttribute("aria-valuetext", $("scrub-label").textContent);
    const frame = readMeshFrame(await api(`/api/studies/${study}/sessions/${p.session}/at/${e.id}`, { raw: true }));
    drawStrokes(frame.header.strokes);
    if (frame.header.faces) {
      viewer.setMesh(frame);
      viewer.describe(`the shape at this event, ${frame.header.parts.length} parts`);
    } else viewer.clear();   // before the first shape, or after New
  };
  scrub.oninput = () => { clearTimeout(pending); pending = setTimeout(show, 60); };
  await show();
}

function drawStrokes(strokes) {
  const canvas = $("replay-sketch");
  const ratio = window.devicePixelRatio || 1;
  canvas.width = canvas.clientWidth * ratio; canvas.height = canvas.clientHeight * ratio;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.lineCap = ctx.lineJoin = "round";
  const all = strokes.flatMap((s) => s.points);
  if (!all.length) return;
  // fit the participant's drawing into this canvas, whatever the size of theirs
  const xs = all.map((p) => p[0]), ys = all.map((p) => p[1]);
  const x0 = Math.min(...xs), y0 = Math.min(...ys);
  const scale = 0.9 * Math.min(canvas.clientWidth / Math.max(1, Math.max(...xs) - x0), canvas.clientHeight / Math.max(1, Math.max(...ys) - y0));
  const ox = (canvas.clientWidth - scale * (Math.max(...xs) - x0)) / 2, oy = (canvas.clientHeight - scale * (Math.max(...ys) - y0)) / 2;
  for (const s of strokes) {
    ctx.lineWidth = Math.max(1, s.width * scale);
    ctx.beginPath();
    s.points.forEach(([x, y], i) => (i ? ctx.lineTo(ox + (x - x0) * scale, oy + (y - y0) * scale) : ctx.moveTo(ox + (x - x0) * scale, oy + (y - y0) * scale)));
    ctx.stroke();
  }
}

if (study && admin) showManage().catch((err) => say(err.message, true));
else showCreate();
