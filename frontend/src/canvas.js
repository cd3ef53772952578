// The sketch canvas: pointer events (mouse, pen with pressure, touch), smooth strokes, an
// eraser that removes whole strokes or the parts of them it wipes over. Strokes are kept in
// the sketch's own frame: the canvas's CSS pixels when the sketch began, as the protocol wants
// them. The whole frame is shown scaled to fit the canvas, at device resolution, grown to take
// in every stroke: a sketch never leaves the page, when the window shrinks or when another
// member, whose window is larger, draws beyond this page's frame.

const ERASER_RADIUS = 10;
const MARGIN = 8;   // around strokes beyond the frame, in the frame's pixels
const REACH = 2;    // strokes beyond the frame are shown up to this many frame sizes away from it
const MAX_WIDTH = 64;   // the protocol's widest stroke
const INK = "#1d1d1f", REMOTE_INK = "#3566b8";

export class SketchPad extends EventTarget {
  constructor(canvas) {
    super();
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.strokes = new Map();       // id -> {points: [[x, y, p]], width, remote}
    this.tool = "pen";
    this.width = 3;
    this.current = null;
    this.erasePath = null;
    this.counter = 0;
    this.prefix = Math.random().toString(36).slice(2, 7);
    this.enabled = true;            // false while offline: a stroke would not reach the server
    this.frame = null;              // the sketch's frame {width, height}
    this.view = { scale: 1, x: 0, y: 0 };   // sketch frame -> canvas CSS pixels
    this.shown = null;              // the region of the sketch's frame on the canvas {x0, y0, x1, y1}
    this.refitLater = false;        // strokes came or went while this page's pen was down
    new ResizeObserver(() => this.resize()).observe(canvas);
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.move(e));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    canvas.addEventListener("pointercancel", (e) => this.up(e));
    this.resize();
  }

  emit(type, detail) { this.dispatchEvent(new CustomEvent(type, { detail })); }

  // the canvas's size in CSS pixels
  get area() { return { width: Math.max(16, this.canvas.clientWidth), height: Math.max(16, this.canvas.clientHeight) }; }

  // the sketch's frame: what outlines and imported drawings are fitted into
  get size() { return this.frame || this.area; }

  resize() {
    const ratio = window.devicePixelRatio || 1;
    const area = this.area;
    this.canvas.width = Math.round(area.width * ratio);
    this.canvas.height = Math.round(area.height * ratio);
    if (!this.frame || (this.isEmpty() && !this.current)) this.frame = area;   // a new sketch takes the page
    this.show(this.bounds());
  }

  // What the canvas shows: the frame fitted to it (with the canvas's spare room beside it),
  // grown to take in every stroke beyond that, up to REACH frame sizes away (a stroke further
  // off would shrink the sketch to nothing).
  bounds() {
    const area = this.area, f = this.frame, reach = REACH * Math.max(f.width, f.height);
    const fit = Math.min(area.width / f.width, area.height / f.height);
    const w = area.width / fit, h = area.height / fit;
    const base = { x0: (f.width - w) / 2, y0: (f.height - h) / 2, x1: (f.width + w) / 2, y1: (f.height + h) / 2 };
    const b = { ...base };
    for (const s of this.strokes.values()) {
      for (const [x, y] of s.points) {
        const cx = Math.min(Math.max(x, -reach), f.width + reach), cy = Math.min(Math.max(y, -reach), f.height + reach);
        if (cx < b.x0) b.x0 = cx; else if (cx > b.x1) b.x1 = cx;
        if (cy < b.y0) b.y0 = cy; else if (cy > b.y1) b.y1 = cy;
      }
    }
    for (const [k, out] of [["x0", -MARGIN], ["y0", -MARGIN], ["x1", MARGIN], ["y1", MARGIN]]) if (b[k] !== base[k]) b[k] += out;
    return b;
  }

  show(b) {
    const area = this.area, ratio = window.devicePixelRatio || 1;
    const scale = Math.min(area.width / (b.x1 - b.x0), area.height / (b.y1 - b.y0));
    this.shown = b;
    this.view = { scale, x: (area.width - (b.x0 + b.x1) * scale) / 2, y: (area.height - (b.y0 + b.y1) * scale) / 2 };
    this.ctx.setTransform(ratio * scale, 0, 0, ratio * scale, ratio * this.view.x, ratio * this.view.y);
    this.emit("view", this.view);
    this.redraw();
  }

  // After strokes came or went: the view grows to show them all, and back when they go.
  refit() {
    const b = this.bounds(), s = this.shown;
    if (b.x0 !== s.x0 || b.y0 !== s.y0 || b.x1 !== s.x1 || b.y1 !== s.y1) this.show(b);
    else this.redraw();
  }

  // Whether points of the sketch's frame lie in the region shown.
  shows(points) {
    const s = this.shown;
    return points.every(([x, y]) => x >= s.x0 && x <= s.x1 && y >= s.y0 && y <= s.y1);
  }

  // a pointer event's place in the sketch's frame
  sketchPoint(e) {
    const r = this.canvas.getBoundingClientRect(), { scale, x, y } = this.view;
    return [(e.clientX - r.left - x) / scale, (e.clientY - r.top - y) / scale];
  }

  // a place in the sketch's frame, in the canvas's CSS pixels
  screenPoint(px, py) { return [px * this.view.scale + this.view.x, py * this.view.scale + this.view.y]; }

  point(e) {
    const [x, y] = this.sketchPoint(e);
    const pressure = e.pointerType === "pen" ? (e.pressure || 0.5) : 0.5;
    return [+x.toFixed(2), +y.toFixed(2), +pressure.toFixed(3)];
  }

  down(e) {
    if (e.button !== 0 && e.pointerType === "mouse") return;
    if (!this.enabled) { this.emit("refused"); return; }
    this.canvas.setPointerCapture(e.pointerId);
    const eraser = this.tool === "eraser" || e.button === 5 || (e.buttons & 32);
    if (eraser) {
      this.erasePath = [this.point(e)];
      return;
    }
    const id = `${this.prefix}-${++this.counter}`;
    // the pen's width on screen, in the sketch's frame
    const width = Math.min(MAX_WIDTH, this.width / this.view.scale);
    this.current = { id, points: [this.point(e)], width: +width.toFixed(2), sent: 0 };
    this.strokes.set(id, this.current);
    this.emit("begin", this.current);
    this.redraw();
  }

  move(e) {
    if (this.erasePath) {
      const a = this.erasePath[this.erasePath.length - 1], b = this.point(e);
      this.erasePath.push(b);
      this.ctx.strokeStyle = "rgba(200, 60, 60, .25)";   // only the new piece of the eraser's trail
      this.ctx.lineWidth = ERASER_RADIUS * 2 / this.view.scale;
      this.ctx.lineCap = "round";
      this.ctx.beginPath();
      this.ctx.moveTo(a[0], a[1]);
      this.ctx.lineTo(b[0], b[1]);
      this.ctx.stroke();
      return;
    }
    if (!this.current) return;
    const points = this.current.points, from = points.length;
    const events = e.getCoalescedEvents ? e.getCoalescedEvents() : [e];
    for (const ev of events.length ? events : [e]) {
      const p = this.point(ev);
      const last = points[points.length - 1];
      if (Math.hypot(p[0] - last[0], p[1] - last[1]) >= 1.5) points.push(p);
    }
    this.emit("points", this.current);
    // only the new pieces of the stroke, unless a whole repaint is on its way anyway
    if (!this.repaint && points.length > from) {
      this.ctx.strokeStyle = INK;
      drawSmooth(this.ctx, points, this.current.width, from, false);
    }
  }

  up(e) {
    if (this.erasePath) {
      const path = this.erasePath;
      this.erasePath = null;
      this.erase(path);
      this.changed();
      return;
    }
    if (!this.current) return;
    const stroke = this.current, points = stroke.points, n = points.length;
    this.current = null;
    if (n >= 2 && !this.repaint) {      // the last piece again, now reaching the pen's end
      this.ctx.strokeStyle = INK;
      drawSmooth(this.ctx, points, stroke.width, n - 1, true);
    }
    if (!this.shows(points) || this.refitLater) this.refit();   // it left the canvas, or others' strokes came meanwhile
    this.refitLater = false;
    this.emit("end", stroke);
  }

  // Split each stroke the eraser path touched into the runs of points it did not touch.
  erase(path) {
    const ids = [], pieces = [];
    const segments = path.map((q, i) => [path[Math.max(0, i - 1)], q]);
    const radius = ERASER_RADIUS / this.view.scale;   // the eraser's size on screen
    const near = (p) => segments.some(([a, b]) => segmentDistance(p, a, b) <= radius);
    for (const [id, s] of this.strokes) {
      const hit = s.points.map(near);
      if (!hit.some(Boolean)) continue;
      ids.push(id);
      let run = [];
      const flush = () => {
        if (run.length >= 2) pieces.push({ id: `${this.prefix}-${++this.counter}`, width: s.width, points: run });
        run = [];
      };
      s.points.forEach((p, i) => { if (hit[i]) flush(); else run.push(p); });
      flush();
    }
    if (ids.length) {
      for (const id of ids) this.strokes.delete(id);
      for (const p of pieces) this.strokes.set(p.id, p);
      this.emit("erase", { ids, pieces });
    }
  }

  // Replace every stroke with the server's (after undo, redo, erase, outline, resume), and
  // the strokes others are drawing now (`drawing`, those not ended yet).
  setStrokes(strokes, drawing = []) {
    const mine = this.current;
    this.strokes = new Map(strokes.map((s) => [s.id, { id: s.id, points: s.points, width: s.width }]));
    for (const d of drawing) {
      if (d.id !== mine?.id) this.strokes.set(d.id, { id: d.id, points: d.points, width: d.width, remote: true });
    }
    if (mine) this.strokes.set(mine.id, mine);
    if (this.isEmpty()) this.resize();   // an empty sketch takes the canvas as it is now
    else this.changed();
  }

  remote(op, message) {
    let points = [];
    if (op === "stroke.begin") {
      this.strokes.set(message.id, { id: message.id, points: message.points, width: message.width, remote: true });
      points = message.points;
    } else if (op === "stroke.points") {
      this.strokes.get(message.id)?.points.push(...message.points);
      points = message.points;
    } else if (op === "stroke.end") {
      this.strokes.set(message.stroke.id, message.stroke);
      points = message.stroke.points;
    } else if (op === "stroke.drop") {   // strokes whose pen went away before they ended
      for (const id of message.ids) if (this.strokes.get(id)?.remote) this.strokes.delete(id);
      this.changed();
      return;
    }
    if (this.shows(points)) this.redraw();
    else this.changed();
  }

  // Strokes came or went: fit them all in now, or once this page's pen is up (the page would
  // move under it).
  changed() {
    if (this.current) { this.refitLater = true; this.redraw(); } else this.refit();
  }

  isEmpty() { return this.strokes.size === 0; }

  // Repaint everything at the next animation frame (at most once a frame, however often asked).
  redraw() {
    if (!this.repaint) this.repaint = requestAnimationFrame(() => this.paint());
  }

  paint() {
    this.repaint = null;
    const ctx = this.ctx;
    ctx.save();
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.restore();
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    for (const s of this.strokes.values()) {
      ctx.strokeStyle = s.remote ? REMOTE_INK : INK;
      drawSmooth(ctx, s.points, s.width, 1, s !== this.current);
    }
    this.emit("redraw", { count: this.strokes.size });
  }
}

// Quadratic curves through the midpoints: smooth strokes from jittery pointer samples.
// Draws the pieces that end at points[from..]; `finished`: the last piece reaches the end point
// (a stroke being drawn stops at the last midpoint, so that later pieces continue it seamlessly).
function drawSmooth(ctx, points, width, from = 1, finished = true) {
  if (!points.length) return;
  if (points.length === 1) {
    ctx.beginPath();
    ctx.fillStyle = ctx.strokeStyle;
    ctx.arc(points[0][0], points[0][1], width / 2, 0, Math.PI * 2);
    ctx.fill();
    return;
  }
  for (let i = Math.max(1, from); i < points.length; i++) {
    const a = points[i - 1], b = points[i];
    const p0 = i > 1 ? mid(points[i - 2], a) : a;
    const p1 = mid(a, b);
    ctx.lineWidth = width * (0.6 + 0.8 * (a[2] ?? 0.5));
    ctx.beginPath();
    ctx.moveTo(p0[0], p0[1]);
    ctx.quadraticCurveTo(a[0], a[1], p1[0], p1[1]);
    if (finished && i === points.length - 1) ctx.lineTo(b[0], b[1]);
    ctx.stroke();
  }
}

function segmentDistance(p, a, b) {
  const dx = b[0] - a[0], dy = b[1] - a[1];
  const t = dx || dy ? Math.max(0, Math.min(1, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy))) : 0;
  return Math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy);
}

function mid(a, b) { return [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2]; }
