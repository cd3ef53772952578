// The 3D viewer: three.js, orbit / pan / zoom, the part-labelled mesh lit and smooth-shaded,
// part colours on demand, selected parts orange (as in the paper), parts the model completed
// (presence below 0.01) in a translucent teal, a lasso for selection and click picking.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const BASE = new THREE.Color("#c9c6bf");
const SELECTED = new THREE.Color("#ff8a1f");
const COMPLETED = new THREE.Color("#7fc8c0");

// part i's colour, as model/meshing.py's part_colours gives it to exported files (sRGB)
const PART_LIGHTNESS = [0.62, 0.45, 0.76];
export function partColour(i) {
  return new THREE.Color().setHSL((i * 0.618033988749895) % 1, 0.6, PART_LIGHTNESS[i % 3], THREE.SRGBColorSpace);
}

export class Viewer extends EventTarget {
  constructor(container, lassoSvg) {
    super();
    this.container = container;
    this.lassoLine = lassoSvg.querySelector("polyline");
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setClearColor("#ffffff");
    container.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.05, 50);
    // shapes live in the canonical box (longest side 1.8): 3.8 units away it fits a 40 degree view
    this.camera.position.set(2.0, 1.35, 2.9);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = false;
    // close enough to see a leg's joint, far enough to see the shape whole: the outline of the
    // view stays a drawing of the shape (and its eye within the protocol's bounds)
    this.controls.minDistance = 0.4;
    this.controls.maxDistance = 12;
    this.controls.maxTargetRadius = 3;   // panning cannot lose the shape either
    this.controls.addEventListener("change", () => this.render());
    this.scene.add(new THREE.HemisphereLight("#ffffff", "#8a8680", 1.6));
    const key = new THREE.DirectionalLight("#ffffff", 1.7);
    key.position.set(-2, 3, 2.5);
    this.camera.add(key);
    this.scene.add(this.camera);
    this.mesh = null;
    this.frame = null;
    // one material for every mesh, its shader compiled now: compiling it when the first shape
    // arrives held that shape back by a few hundred milliseconds
    this.material = new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.65, metalness: 0.0, side: THREE.DoubleSide });
    const probe = new THREE.BufferGeometry();
    probe.setAttribute("position", new THREE.BufferAttribute(new Float32Array(9), 3));
    probe.setAttribute("normal", new THREE.BufferAttribute(new Float32Array(9), 3));
    probe.setAttribute("color", new THREE.BufferAttribute(new Float32Array(9), 3));
    const warm = new THREE.Mesh(probe, this.material);
    this.scene.add(warm);
    this.renderer.compile(this.scene, this.camera);
    this.scene.remove(warm);
    probe.dispose();
    this.selection = new Set();
    this.others = new Map();        // part -> colour of another participant who selected it
    this.partColours = false;
    this.selectMode = false;
    this.lasso = null;
    new ResizeObserver(() => this.resize()).observe(container);
    const dom = this.renderer.domElement;
    // the keyboard's way to look around: focus the view, arrows turn it, + and - zoom
    dom.tabIndex = 0;
    dom.setAttribute("role", "application");
    dom.setAttribute("aria-roledescription", "3D view");
    this.describe("no shape yet");
    dom.addEventListener("keydown", (e) => this.key(e));
    dom.addEventListener("pointerdown", (e) => this.down(e));
    dom.addEventListener("pointermove", (e) => this.move(e));
    dom.addEventListener("pointerup", (e) => this.up(e));
    this.resize();
  }

  emit(type, detail) { this.dispatchEvent(new CustomEvent(type, { detail })); }

  // what a screen reader says of the view
  describe(shape) {
    this.renderer.domElement.setAttribute("aria-label", `3D view: ${shape}. Arrow keys turn it, plus and minus zoom.`);
  }

  key(e) {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const step = Math.PI / 12;
    const turns = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] };
    if (turns[e.key]) this.turn(...turns[e.key]);
    else if (e.key === "+" || e.key === "=") this.zoom(1 / 1.2);
    else if (e.key === "-") this.zoom(1.2);
    else return;
    e.preventDefault();
  }

  // turn the camera about its target by azimuth and elevation (radians), as a drag would
  turn(azimuth, elevation) {
    const target = this.controls.target, offset = this.camera.position.clone().sub(target);
    const s = new THREE.Spherical().setFromVector3(offset);
    s.theta -= azimuth;
    s.phi = Math.min(Math.PI - 0.05, Math.max(0.05, s.phi - elevation));
    this.camera.position.copy(target).add(offset.setFromSpherical(s));
    this.controls.update();
  }

  zoom(factor) {
    const target = this.controls.target, offset = this.camera.position.clone().sub(target);
    const distance = Math.min(this.controls.maxDistance, Math.max(this.controls.minDistance, offset.length() * factor));
    this.camera.position.copy(target).add(offset.setLength(distance));
    this.controls.update();
  }

  resize() {
    const w = Math.max(16, this.container.clientWidth), h = Math.max(16, this.container.clientHeight);
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  // Draw at the next animation frame, once however often asked: a state message repaints the
  // selection and the people, then the new mesh arrives, and software WebGL draws slowly.
  render() {
    if (this.renderQueued) return;
    this.renderQueued = true;
    requestAnimationFrame(() => {
      this.renderQueued = false;
      this.renderer.render(this.scene, this.camera);
    });
  }

  // The client's view, as the protocol names it.
  view() {
    const p = this.camera.position, t = this.controls.target;
    return { eye: [p.x, p.y, p.z], target: [t.x, t.y, t.z], fov: this.camera.fov, aspect: this.camera.aspect };
  }

  setMesh(frame) {
    this.frame = frame;
    const indexed = new THREE.BufferGeometry();
    indexed.setAttribute("position", new THREE.BufferAttribute(new Float32Array(frame.vertices), 3));
    indexed.setIndex(new THREE.BufferAttribute(new Uint32Array(frame.faces), 1));
    indexed.computeVertexNormals();
    const geometry = indexed.toNonIndexed();     // one colour per face: part ids live on faces
    geometry.setAttribute("color", new THREE.BufferAttribute(new Float32Array(frame.header.faces * 9), 3));
    if (this.mesh) { this.scene.remove(this.mesh); this.mesh.geometry.dispose(); }
    this.mesh = new THREE.Mesh(geometry, this.material);
    this.scene.add(this.mesh);
    this.completed = new Set(frame.header.completed || []);
    this.paint();
  }

  clear() {
    if (!this.mesh) return;
    this.scene.remove(this.mesh);
    this.mesh.geometry.dispose();
    this.mesh = this.frame = null;
    this.describe("no shape yet");
    this.render();
  }

  setSelection(parts) { this.selection = new Set(parts); this.paint(); }

  // the other participants' selections, each in their colour: [{colour, selection}]
  setOthers(people) {
    this.others = new Map();
    for (const p of people) for (const part of p.selection) this.others.set(part, new THREE.Color(p.colour).lerp(BASE, 0.35));
    this.paint();
  }

  setPartColours(on) { this.partColours = on; this.paint(); }

  paint() {
    if (!this.mesh) { this.render(); return; }
    const colours = this.mesh.geometry.getAttribute("color");
    const parts = this.frame.parts;
    for (let f = 0; f < parts.length; f++) {
      const part = parts[f];
      const c = this.selection.has(part) ? SELECTED : this.others.get(part) || (this.completed.has(part) ? COMPLETED
        : this.partColours ? partColour(part) : BASE);
      for (let k = 0; k < 3; k++) colours.setXYZ(3 * f + k, c.r, c.g, c.b);
    }
    colours.needsUpdate = true;
    this.render();
  }

  // --- selection: a lasso drag or a click, only in select mode

  setSelectMode(on) {
    this.selectMode = on;
    this.controls.enabled = !on;
    this.renderer.domElement.style.cursor = on ? "crosshair" : "";
  }

  local(e) {
    const r = this.renderer.domElement.getBoundingClientRect();
    return [(e.clientX - r.left) / r.width, (e.clientY - r.top) / r.height];
  }

  down(e) {
    if (!this.selectMode || e.button !== 0) return;
    this.renderer.domElement.setPointerCapture(e.pointerId);
    this.lasso = [this.local(e)];
  }

  move(e) {
    if (!this.lasso) return;
    this.lasso.push(this.local(e));
    const r = this.renderer.domElement.getBoundingClientRect();
    this.lassoLine.setAttribute("points", this.lasso.map(([x, y]) => `${x * r.width},${y * r.height}`).join(" "));
  }

  up(e) {
    if (!this.lasso) return;
    const lasso = this.lasso;
    this.lasso = null;
    this.lassoLine.setAttribute("points", "");
    const mode = e.shiftKey ? "add" : e.altKey ? "remove" : "set";
    const r = this.renderer.domElement.getBoundingClientRect();
    const span = lasso.reduce((m, p) => Math.max(m, Math.hypot((p[0] - lasso[0][0]) * r.width, (p[1] - lasso[0][1]) * r.height)), 0);
    if (span < 6) {                      // a click: the part under the pointer
      const face = this.pick(lasso[lasso.length - 1]);
      this.emit("select", face === null ? { parts: [], mode } : { faces: [face], mode });
    } else if (lasso.length >= 3) {
      this.emit("select", { lasso, mode, view: this.view() });
    }
  }

  pick([x, y]) {
    if (!this.mesh) return null;
    const ray = new THREE.Raycaster();
    ray.setFromCamera(new THREE.Vector2(2 * x - 1, 1 - 2 * y), this.camera);
    const hit = ray.intersectObject(this.mesh)[0];
    return hit ? hit.faceIndex : null;
  }
}
