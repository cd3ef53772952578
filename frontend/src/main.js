// Wiring: the sketch pad and the viewer talk to the server through the connection; the
// toolbar, shortcuts and status bar drive and report it. The server holds the truth (strokes,
// shape, selection, history); the page shows it and streams the pen.

import { Connection } from "./connection.js";
import { SketchPad } from "./canvas.js";
import { Viewer, partColour } from "./viewer.js";
import { StudyPanel, fetchParticipant } from "./study_panel.js";
import { onWhite } from "./images.js";

const $ = (id) => document.getElementById(id);
const pad = new SketchPad($("sketch"));
const viewer = new Viewer($("viewer"), $("lasso"));
const stats = { latencies: [], breakdown: [], meshes: 0, errors: [] };   // read by the browser tests
window.sens = { stats, pad, viewer };

const hash = new URLSearchParams(location.hash.slice(1));
const studyToken = hash.get("study");
let studyInfo = null;
if (studyToken) {
  try { studyInfo = await fetchParticipant(studyToken); } catch (err) { $("message").textContent = err.message; }
}
const shared = studyInfo ? studyInfo.session : hash.get("s");
const wsUrl = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
const ownSession = sessionStorage.getItem("sens-session");
const session = shared || ownSession;
const conn = new Connection(wsUrl, session, session === ownSession ? sessionStorage.getItem("sens-participant") : null,
  studyInfo ? studyInfo.label : localStorage.getItem("sens-name"));
if (studyInfo) {
  document.querySelector(".panes").classList.add("with-study");
  $("share").hidden = true;
  conn.addEventListener("state", () => { if (!window.sens.study) window.sens.study = new StudyPanel($("study"), studyToken, studyInfo, conn, say); });
  // back online (the server restarted, say): the panel shows what the server recorded
  conn.addEventListener("status", ({ detail }) => { if (detail.state === "online") window.sens.study?.sync(); });
}
window.sens.conn = conn;

let state = { revision: 0, selection: [], shape: null, undo: 0, redo: 0, live: true };
let penUp = null;        // when the last stroke ended, for the pen-up -> shape latency
let penUpRevision = Infinity;   // the revision its ack names: a mesh of an older one does not show it
let acked = null;        // when the server acknowledged it
let timing = null;       // "shape in N ms" of the last shape a pen-up asked for, until the shape is gone
// true from a pen-up until the shape that includes that stroke is on screen
Object.defineProperty(stats, "awaiting", { get: () => penUp !== null });

// ---------------------------------------------------------------- messages

function say(text, error = false, seconds = error ? 8 : 4) {
  const m = $("message");
  m.textContent = text;
  m.className = error ? "error" : "";
  if (error) stats.errors.push(text);
  clearTimeout(say.timer);
  say.timer = setTimeout(() => { m.textContent = ""; }, seconds * 1000);
}

let strokeLost = 0;
function failed(err) {
  if (err && err.code === "disconnected") return;
  if (err && err.code === "unknown_stroke") {   // said once: every later piece of that stroke is refused too
    if (performance.now() - strokeLost > 2000) say("That stroke did not reach the server: draw it again.", true);
    strokeLost = performance.now();
    return;
  }
  say(err && err.message ? err.message : String(err), true);
}

function request(op, fields) {
  return conn.request(op, fields).then((reply) => {
    if (reply.undo !== undefined) { state.undo = reply.undo; state.redo = reply.redo; }
    refresh();
    return reply;
  }, (err) => { failed(err); throw err; });
}

function applyState(detail) {
  const before = state;
  state = detail;
  const lost = (before.selection || []).filter((p) => detail.shape && !detail.shape.parts.includes(p));
  if (lost.length && before.session === detail.session) say(`${named(lost, true)} left your selection: the new shape has no such part.`);
  if (!detail.shape) { $("latency").textContent = "shape –"; timing = null; }
  if (detail.fresh || !detail.strokes.length) $("spinner").hidden = true;   // no shape is on its way
  sessionStorage.setItem("sens-session", detail.session);
  sessionStorage.setItem("sens-participant", detail.you.id);
  // the address names the session: a reload, a bookmark or a copied address comes back to it
  if (!studyInfo && location.hash !== `#s=${detail.session}`) history.replaceState(null, "", `#s=${detail.session}`);
  showPeople(detail.participants);
  pad.setStrokes(detail.strokes, detail.drawing || []);
  viewer.setSelection(detail.selection);
  $("live").checked = detail.live;
  if (!detail.shape) { viewer.clear(); $("announce").textContent = ""; }
  refresh();
}

// another session's address typed or pasted into this tab's address bar: go there
window.addEventListener("hashchange", () => {
  const token = new URLSearchParams(location.hash.slice(1)).get("s");
  if (!studyInfo && token && token !== conn.session) location.reload();
});

// after a refused local edit, take the server's state again
function resync() { conn.hello().then(applyState, failed); }

// ---------------------------------------------------------------- other participants

let people = [];
function showPeople(list) {
  people = list;
  const me = conn.participant;
  $("people").replaceChildren(...list.filter((p) => p.online).map((p) => {
    const span = document.createElement("span");
    span.className = "person";
    span.style.setProperty("--colour", p.colour);
    span.textContent = p.id === me ? `${p.name} (you)` : p.name;
    return span;
  }));
  viewer.setOthers(list.filter((p) => p.id !== me && p.online));
  const here = new Set(list.filter((p) => p.online).map((p) => `cursor-${p.id}`));
  for (const dot of [...$("cursors").children]) if (!here.has(dot.id)) dot.remove();   // those who left
}
conn.addEventListener("participants", ({ detail }) => showPeople(detail.participants));
conn.addEventListener("cursor", ({ detail }) => {
  let dot = $("cursor-" + detail.participant);
  const who = people.find((p) => p.id === detail.participant);
  if (detail.x === null) { dot?.remove(); return; }
  if (!dot) {
    dot = document.createElement("div");
    dot.id = "cursor-" + detail.participant;
    dot.className = "cursor";
    $("cursors").appendChild(dot);
  }
  dot.textContent = who ? who.name : "";
  dot.style.setProperty("--colour", who ? who.colour : "#888");
  dot.dataset.x = detail.x;   // cursors travel in the sketch's frame
  dot.dataset.y = detail.y;
  placeCursor(dot);
  dot.classList.remove("idle");
  clearTimeout(dot.idle);
  dot.idle = setTimeout(() => dot.classList.add("idle"), 5000);   // its owner has stopped here
});
function placeCursor(dot) {
  const [x, y] = pad.screenPoint(+dot.dataset.x, +dot.dataset.y);
  dot.style.transform = `translate(${x}px, ${y}px)`;
}
pad.addEventListener("view", () => { for (const dot of $("cursors").children) placeCursor(dot); });
let lastCursor = 0;
$("sketch").addEventListener("pointermove", (e) => {
  const now = performance.now();
  // while the pen is down the stroke itself shows where it is
  if (e.buttons || now - lastCursor < 50 || !conn.open) return;
  lastCursor = now;
  const [x, y] = pad.sketchPoint(e);
  conn.send("cursor", { x: Math.round(x), y: Math.round(y) });
});
$("sketch").addEventListener("pointerleave", () => conn.open && conn.send("cursor", { x: null, y: null }));

conn.addEventListener("status", ({ detail }) => {
  const c = $("conn");
  c.className = "conn " + (detail.state === "online" ? "online" : detail.state === "offline" ? "offline" : "");
  c.textContent = detail.state === "online" ? "online" : detail.state === "offline" ? "offline, reconnecting…" : "connecting…";
  refresh();
});
conn.addEventListener("rtt", ({ detail }) => { $("rtt").textContent = `RTT ${detail.rtt.toFixed(0)} ms`; });
conn.addEventListener("notice", ({ detail }) => say(detail.message, false, detail.seconds));
conn.addEventListener("error", ({ detail }) => {
  $("spinner").hidden = true;
  // a stroke the server never had (its start lost while the connection came back): the
  // sketch is taken from the server, once
  if (detail.code === "unknown_stroke" && performance.now() - strokeLost > 2000) resync();
  failed(detail);
});
conn.addEventListener("state", ({ detail }) => applyState(detail));
conn.addEventListener("cleared", ({ detail }) => say(`${detail.name} started a new sketch: Undo brings the old one back.`));
conn.addEventListener("busy", () => { $("spinner").hidden = false; });
conn.addEventListener("selection", ({ detail }) => {
  if (detail.participant === conn.participant) {
    state.selection = detail.parts;
    viewer.setSelection(detail.parts);
    refresh();
  } else {
    const p = people.find((q) => q.id === detail.participant);
    if (p) { p.selection = detail.parts; viewer.setOthers(people.filter((q) => q.id !== conn.participant && q.online)); }
  }
});
for (const op of ["stroke.begin", "stroke.points", "stroke.end", "stroke.drop"]) {
  conn.addEventListener(op, ({ detail }) => { pad.remote(op, detail); refresh(); });
}
conn.addEventListener("mesh", ({ detail }) => {
  viewer.setMesh(detail);
  const built = performance.now();
  state.shape = { parts: detail.header.parts, presence: detail.header.presence };
  $("spinner").hidden = true;
  const completed = (detail.header.completed || []).length;
  const read = detail.header.category ? `, read as ${detail.header.category}` : "";
  const what = `${detail.header.parts.length} parts${completed ? ` (${completed} completed by the model)` : ""}${read}`;
  viewer.describe(what);
  $("announce").textContent = `Shape ready: ${what}.`;
  requestAnimationFrame(() => {            // on screen once the next frame has been drawn
    stats.meshes += 1;
    if (penUp !== null && detail.header.revision >= penUpRevision) {
      const ms = performance.now() - penUp;
      stats.latencies.push(ms);
      stats.breakdown.push({ total: ms, compute: detail.header.compute_ms, received: detail.received - penUp,
                             built: built - penUp, acked: acked - penUp });
      timing = `shape in ${ms.toFixed(0)} ms`;
      penUp = null;
    } else timing = null;   // the time of an earlier shape is not this one's
    // a shape that no pen-up asked for (undo, an import, another member's stroke) still says what it was read as
    $("latency").textContent = timing ? timing + read : detail.header.category ? `shape read as ${detail.header.category}` : "shape shown";
  });
  refresh();
});


// ---------------------------------------------------------------- drawing

const CHUNK_MS = 30;   // points are streamed in small batches while the pen moves
pad.addEventListener("begin", ({ detail }) => {
  detail.sent = detail.points.length;
  conn.send("stroke.begin", { id: detail.id, width: detail.width, points: detail.points });
  $("sketch-hint").hidden = true;
});
pad.addEventListener("points", ({ detail }) => {
  const now = performance.now();
  if (now - (detail.lastSent || 0) < CHUNK_MS) return;
  detail.lastSent = now;
  const fresh = detail.points.slice(detail.sent);
  if (!fresh.length) return;
  detail.sent = detail.points.length;
  conn.send("stroke.points", { id: detail.id, points: fresh });
});
pad.addEventListener("end", ({ detail }) => {
  const rest = detail.points.slice(detail.sent);
  const selected = (state.selection || []).length > 0;   // the server keeps the shape: the strokes are for Redraw parts
  if (state.live && selected) {
    say(`Live waits while parts are selected: Redraw parts${keyHint("D")} makes them from the sketch; `
      + `${TOUCH ? "an empty selection" : "Esc"} lets the whole shape follow.`);
  }
  penUp = state.live && !selected ? performance.now() : null;
  penUpRevision = Infinity;
  request("stroke.end", { id: detail.id, points: rest })
    .then((ack) => { acked = performance.now(); penUpRevision = ack.revision; })
    .catch((err) => {   // no shape will answer it
      penUp = null;
      if (err && err.code === "disconnected") say("The connection dropped before that stroke was saved: draw it again once online.", true);
      resync();
    });
});
pad.addEventListener("refused", () => say("Not connected: drawing resumes once the connection is up.", true));
pad.addEventListener("erase", ({ detail }) => {
  request("erase", detail).catch(resync);
});
pad.addEventListener("redraw", ({ detail }) => {
  $("sketch-hint").hidden = detail.count > 0;
  $("sketch").setAttribute("aria-label", `Sketch: ${detail.count ? `${detail.count} stroke${detail.count > 1 ? "s" : ""}` : "empty"}. `
    + "Draw here with a mouse, pen or finger.");
});

// ---------------------------------------------------------------- actions

function setTool(tool) {
  pad.tool = tool === "eraser" ? "eraser" : "pen";
  viewer.setSelectMode(tool === "select");
  for (const name of ["pen", "eraser", "select"]) {
    const b = $("tool-" + name);
    b.classList.toggle("active", name === tool);
    b.setAttribute("aria-pressed", String(name === tool));
  }
  $("sketch").style.cursor = pad.tool === "eraser" ? "cell" : "crosshair";
  refresh();   // the parts' buttons come with select mode
}

const DONE = { refine: "Refined", replace: "Redrew", take: "Took" };
// "part 3", "parts 3, 4" (capitalised to begin a sentence)
const named = (parts, capital = false) => `${capital ? "P" : "p"}art${parts.length > 1 ? "s" : ""} ${parts.join(", ")}`;
function modelOp(op, fields = {}) {
  $("spinner").hidden = false;
  const selected = state.selection || [];
  return request(op, fields).then((reply) => {
    const parts = reply.parts || selected;
    const empty = reply.empty || [];
    if (reply.unchanged) say(op === "refine"
      ? `Refine gives ${named(parts)} as ${parts.length > 1 ? "they are" : "it is"}: it makes the selection from the other parts, which have not changed. Redraw ${parts.length > 1 ? "them" : "it"} to change ${parts.length > 1 ? "them" : "it"}.`
      : `${named(parts, true)} came out as ${parts.length > 1 ? "they were" : "it was"}: nothing changed.`);
    else if (reply.from_category) say(`Took ${named(parts)} of a ${reply.from_category} into this ${reply.category}: `
      + `a slot of another kind of shape holds another kind of part. Undo goes back.`, true);
    else if (empty.length) say(`${named(empty, true)} came out empty: Undo brings ${empty.length > 1 ? "them" : "it"} back.`, true);
    else if (op === "outline") say("The shape's outline replaced the sketch: erase and redraw it; Undo brings the strokes back.");
    else if (DONE[op]) say(`${DONE[op]} ${named(parts)}. Undo goes back.`);
  }, () => {}).finally(() => { $("spinner").hidden = true; });
}

// An image goes to the server as base64 in one text frame, which holds at most 256 KB: a
// photo is scaled down (and sent as JPEG if PNG is too big) until it fits, paper white
// under any transparency.
const IMAGE_CHARS = 240 * 1024;

async function imageForTracing(file) {
  const bitmap = await createImageBitmap(file);
  for (const side of [1600, 1200, 900, 640]) {
    const page = onWhite(bitmap, bitmap.width, bitmap.height, Math.min(1, side / Math.max(bitmap.width, bitmap.height)));
    for (const [type, quality] of [["image/png"], ["image/jpeg", 0.92], ["image/jpeg", 0.8]]) {
      const url = page.toDataURL(type, quality);
      const data = url.slice(url.indexOf(",") + 1);
      if (data.length <= IMAGE_CHARS) return data;
    }
  }
  throw new Error("the image is too detailed to send");
}

async function importImage(file) {
  if (!file || !/^image\/(png|jpeg|webp)$/.test(file.type)) { say("Import takes a PNG, JPEG or WebP image.", true); return; }
  let image;
  try { image = await imageForTracing(file); } catch (err) { say(`Could not read ${file.name}: ${err.message}`, true); return; }
  await modelOp("trace", { image, canvas: pad.size, mode: "replace" });   // live: the shape follows
}

const actions = {
  pen: () => setTool("pen"),
  eraser: () => setTool("eraser"),
  select: () => setTool(viewer.selectMode ? "pen" : "select"),
  undo: () => request("undo").then((r) => { if (r.change) say(`Undid ${r.change}.`); }, () => {}),
  redo: () => request("redo").then((r) => { if (r.change) say(`Redid ${r.change}.`); }, () => {}),
  clear: () => {
    const others = people.filter((p) => p.online && p.id !== conn.participant).length;
    if (others && !confirm(`Start a new sketch for everyone in this session (${others + 1} people)? Undo brings this one back.`)) return;
    request("clear").catch(() => {});
  },
  generate: () => {
    if (pad.isEmpty()) { say("Draw something first.", true); return; }
    penUp = performance.now();
    penUpRevision = 0;      // the sketch stays as it is: whichever shape comes next shows it
    $("spinner").hidden = false;
    request("generate").catch(() => { $("spinner").hidden = true; });
  },
  live: () => request("live", { on: $("live").checked }).then(() => { state.live = $("live").checked; }).catch(() => {}),
  refine: () => modelOp("refine"),
  replace: () => modelOp("replace"),
  outline: () => modelOp("outline", { view: viewer.view(), canvas: pad.size, mode: "replace" }),
  import: () => $("import-file").click(),
  export: async () => {
    const format = $("export-format").value;
    let reply;
    try { reply = await request("export", { format }); } catch (_) { return; /* reported */ }
    say("Meshing the export…");
    try {
      const r = await fetch(reply.url);
      if (!r.ok) throw new Error((await r.json().catch(() => ({}))).error || r.statusText);
      // the server names the file after the session and the revision it shows
      const name = /filename="([^"]+)"/.exec(r.headers.get("Content-Disposition") || "")?.[1] || `sens-shape.${format}`;
      const a = document.createElement("a");
      a.href = URL.createObjectURL(await r.blob());
      a.download = name;
      document.body.appendChild(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(a.href), 60_000);
      say(`Exported ${name}.`);
    } catch (err) { say(`The export failed: ${err.message}`, true); }
  },
  share: async () => {
    const link = `${location.origin}${location.pathname}#s=${conn.session}`;
    try { await navigator.clipboard.writeText(link); say("Link copied: anyone who opens it joins this session."); }
    catch (_) { say(`Share this link: ${link}`); }
  },
  partColours: () => viewer.setPartColours($("part-colours").checked),
  save: async () => {
    const name = prompt("A name for this shape in the library:", "my shape");
    if (name === null) return;
    try { const r = await request("save", { name: name.trim() || "untitled" }); say(`Saved to the library as #${r.shape}.`); }
    catch (_) { /* reported */ }
  },
  take: async () => {
    if (!(state.selection || []).length) { say("Select the parts to replace first.", true); return; }
    const shapes = await (await fetch("/api/shapes")).json();
    $("library-list").replaceChildren(...(shapes.length ? shapes : []).map((s) => {
      const li = document.createElement("li");
      const b = document.createElement("button");
      b.type = "button";   // not the form's default: Enter in the link box takes from the link
      b.textContent = "Take";
      b.setAttribute("aria-label", `Take parts from #${s.id} ${s.name}`);
      b.onclick = (e) => { e.preventDefault(); $("library").close(); modelOp("take", { shape: s.id }); };
      const img = new Image(96, 96);   // the parts Take would bring orange, the rest grey
      img.loading = "lazy";
      img.alt = "";
      img.onerror = () => img.remove();
      img.src = `/api/shapes/${s.id}.png?parts=${state.selection.join(",")}`;
      const label = document.createElement("span");
      label.textContent = `#${s.id} ${s.name}`;
      const when = document.createElement("small");
      when.className = "muted";
      when.textContent = new Date(s.created * 1000).toLocaleString();
      label.append(document.createElement("br"), when);
      li.append(img, label, b);
      return li;
    }));
    if (!shapes.length) $("library-list").textContent = "The library is empty: Save a shape first.";
    $("library").showModal();
  },
  deselect: () => { if (state.selection.length) request("select", { parts: [], mode: "set" }).catch(() => {}); },
};

viewer.addEventListener("select", ({ detail }) => {
  if (!state.shape) { say("There is no shape yet: draw and generate first.", true); return; }
  // faces and a lasso name the mesh on screen: the server refuses them if its shape has changed since
  const picked = detail.faces || detail.lasso ? { ...detail, revision: viewer.frame.header.revision } : detail;
  request("select", picked).catch(() => {});
});

for (const [id, action] of [["tool-pen", "pen"], ["tool-eraser", "eraser"], ["tool-select", "select"], ["undo", "undo"],
  ["redo", "redo"], ["clear", "clear"], ["generate", "generate"], ["refine", "refine"], ["replace", "replace"],
  ["outline", "outline"], ["import", "import"], ["export", "export"], ["share", "share"], ["save", "save"], ["take", "take"]]) {
  $(id).addEventListener("click", actions[action]);
}
$("import-file").addEventListener("change", () => {
  const file = $("import-file").files[0];
  $("import-file").value = "";   // the same file again is a new import
  if (file) importImage(file);
});
$("sketch").addEventListener("dragover", (e) => { e.preventDefault(); });
$("sketch").addEventListener("drop", (e) => { e.preventDefault(); importImage(e.dataTransfer.files[0]); });
$("live").addEventListener("change", actions.live);
$("part-colours").addEventListener("change", actions.partColours);
$("width").addEventListener("input", () => { pad.width = +$("width").value; });
$("name").value = localStorage.getItem("sens-name") || "";
$("name").addEventListener("change", () => {
  const name = $("name").value.trim();
  localStorage.setItem("sens-name", name);
  conn.name = name || null;
  if (conn.open && name) conn.hello().then(applyState, failed);
});

const KEYS = { p: "pen", e: "eraser", s: "select", g: "generate", r: "refine", d: "replace", o: "outline", x: "export", n: "clear",
  t: "take", i: "import" };
$("take-from-link").addEventListener("click", (e) => {
  const link = $("take-link").value.trim();
  const token = new URLSearchParams(link.split("#")[1] || "").get("s") || link;
  if (!token) { e.preventDefault(); return; }
  modelOp("take", { session: token });
});
// a shortcut does what its button does; while the button is disabled, it says why if it can
const BUTTON = { pen: "tool-pen", eraser: "tool-eraser", select: "tool-select" };
const WANTS_SELECTION = new Set(["refine", "replace", "take"]);
function shortcut(action) {
  if (!$(BUTTON[action] || action)?.disabled) actions[action]();
  else if (conn.open && WANTS_SELECTION.has(action)) say(state.shape ? "Select parts first: press S, then pick them." : "There is no shape yet: draw first.");
}
$("shortcuts").checked = localStorage.getItem("sens-shortcuts") !== "off";
$("shortcuts").addEventListener("change", () => localStorage.setItem("sens-shortcuts", $("shortcuts").checked ? "on" : "off"));
window.addEventListener("keydown", (e) => {
  // typing goes to text boxes; a checkbox or the width slider just clicked keeps the shortcuts
  if (e.target.closest("input:not([type=checkbox]):not([type=range]), select, textarea") || document.querySelector("dialog[open]")) return;
  const key = e.key.toLowerCase();
  if ((e.ctrlKey || e.metaKey) && key === "z") { e.preventDefault(); shortcut(e.shiftKey ? "redo" : "undo"); return; }
  if ((e.ctrlKey || e.metaKey) && key === "y") { e.preventDefault(); shortcut("redo"); return; }
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  if (key === "escape") { actions.deselect(); return; }
  if (!$("shortcuts").checked) return;   // single keys off: speech input and screen readers type letters
  if (key === "l") { $("live").checked = !$("live").checked; actions.live(); return; }
  if (key === "c") { $("part-colours").checked = !$("part-colours").checked; actions.partColours(); return; }
  if (key === "[" || key === "]") { $("width").value = +$("width").value + (key === "]" ? 1 : -1); pad.width = +$("width").value; return; }
  if (KEYS[key]) { e.preventDefault(); shortcut(KEYS[key]); }
});

const TOUCH = matchMedia("(pointer: coarse)").matches;
const keyHint = (k) => (TOUCH ? "" : ` (${k})`);   // shortcut keys, named where there is a keyboard

// Buttons say what can be done now.
function refresh() {
  const online = conn.open, shape = !!state.shape, selected = (state.selection || []).length > 0;
  pad.enabled = online;
  $("generate").disabled = !online;
  $("undo").disabled = !online || !state.undo;
  $("redo").disabled = !online || !state.redo;
  $("refine").disabled = !online || !selected;
  $("replace").disabled = !online || !selected;
  $("outline").disabled = !online || !shape;
  $("import").disabled = !online;
  $("export").disabled = !online || !shape;
  $("save").disabled = !online || !shape;
  $("take").disabled = !online || !selected;
  $("clear").disabled = !online;
  $("tool-select").disabled = !shape;
  if (!shape && viewer.selectMode) setTool("pen");   // nothing to select any more (New, undo to an empty sketch)
  $("selection-info").textContent = selected ? `selected parts: ${state.selection.join(", ")}` : "no selection";
  showParts(shape && (viewer.selectMode || selected));
  // the next step, for someone who has never seen the studio
  $("viewer-hint").textContent = !shape ? (TOUCH ? "The shape appears here. Drag to orbit, pinch to zoom, two fingers to pan."
    : "The shape appears here. Drag to orbit, right-drag to pan, scroll to zoom.")
    : selected ? `Refine${keyHint("R")} regenerates the orange parts; or draw them anew and press Redraw parts${keyHint("D")}.`
      : viewer.selectMode ? `${TOUCH ? "Drag" : "Drag a lasso"} around a part, ${TOUCH ? "tap" : "click"} one, or press its number above.`
        : `Next: press Select${keyHint("S")}, then pick parts in the view.`;
}

// The parts as buttons beside the 3D view, in select mode or while some are selected: the
// keyboard's and touch's way to select (a press adds or removes one part, no modifier key)
function showParts(on) {
  const list = $("parts-list");
  if (!on) {
    if (!list.hidden && list.contains(document.activeElement)) viewer.renderer.domElement.focus();   // not lost to the page
    list.hidden = true;
    list.replaceChildren();
    delete list.dataset.keys;
    return;
  }
  list.hidden = false;
  const selection = new Set(state.selection || []);
  const completed = new Set(viewer.completed || []);
  const keys = state.shape.parts.map((p) => `${p}:${selection.has(p)}:${completed.has(p)}`).join();
  if (list.dataset.keys === keys) return;   // as it is: keep the buttons (and the focus on one)
  const focused = document.activeElement?.dataset?.part;
  list.dataset.keys = keys;
  list.replaceChildren(...state.shape.parts.map((p, i) => {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "part-chip";
    b.dataset.part = p;
    b.tabIndex = String(p) === focused || (focused === undefined && i === 0) ? 0 : -1;   // one Tab stop; arrows move
    b.textContent = p;
    b.style.setProperty("--part", partColour(p).getStyle());
    b.setAttribute("aria-pressed", String(selection.has(p)));
    b.setAttribute("aria-label", `Part ${p}${completed.has(p) ? ", completed by the model" : ""}`);
    b.onclick = () => request("select", { parts: [p], mode: selection.has(p) ? "remove" : "add" }).catch(() => {});
    return b;
  }));
  if (focused !== undefined) list.querySelector(`[data-part="${focused}"]`)?.focus();
}
$("parts-list").addEventListener("keydown", (e) => {
  const chips = [...$("parts-list").querySelectorAll(".part-chip")];
  const at = chips.indexOf(document.activeElement);
  const to = { ArrowRight: at + 1, ArrowDown: at + 1, ArrowLeft: at - 1, ArrowUp: at - 1, Home: 0, End: chips.length - 1 }[e.key];
  if (at < 0 || to === undefined) return;
  e.preventDefault();
  const chip = chips[(to + chips.length) % chips.length];
  for (const c of chips) c.tabIndex = c === chip ? 0 : -1;
  chip.focus();
});

setTool("pen");
refresh();
