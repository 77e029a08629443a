// The 3D view of a Board (board.js): the structure as built (or as planned, at Validate)
// with three.js (vendored in ../vendor/three/, imported on first use), drawn on demand
// whenever the board changes: placed bricks solid in their status's (or their load's)
// colour, pending ones as translucent ghosts, the board's layer slider applied, the
// highlighted brick unlit in one bright colour. Drag to turn it, the wheel to zoom.
// Without WebGL it says so in its place and the top view is all there is.

import { el } from "./dom.js";

const STUD = 1; // three.js units per stud (8 mm)
const HEIGHT = 9.6 / 8; // a brick's height in studs
const KNOB_H = 1.7 / 8, KNOB_R = 2.4 / 8;
const COLOURS = {
  pending: 0xb9bfc8, placed: 0x2e9d55, defective: 0xd64541, removed: 0xb9bfc8, planned: 0x4f86c6,
};
export const HIGHLIGHT = 0xe040fb; // the highlighted brick, unlit: exactly this colour on screen
const REPAIRED = 0xf08c00;

let three = null; // the module, once imported
async function loadThree() {
  if (!three) three = await import("../vendor/three/three.module.js");
  return three;
}

export class View3D {
  constructor(host, board) {
    this.host = host;
    this.board = board;
    this.renderer = null;
    this.failed = null;
    this.frames = 0;
    this.orbit = { theta: -0.6, phi: 0.95, radius: null };
    this.target = null;
    this.materials = new Map();
    this.geometries = new Map();
    this.pending = false;
    board.subscribe(() => this.update());
  }

  async start() {
    if (this.renderer || this.failed) return;
    let T;
    try {
      T = await loadThree();
      this.renderer = new T.WebGLRenderer({ antialias: true });
    } catch (err) {
      this.fail(`3D view unavailable: ${err && err.message ? err.message : err} (the top view shows the build)`);
      return;
    }
    const r = this.renderer;
    r.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    r.setClearColor(0xf4f6f9, 1);
    this.scene = new T.Scene();
    this.camera = new T.PerspectiveCamera(40, 4 / 3, 0.1, 2000);
    this.scene.add(new T.HemisphereLight(0xffffff, 0x8090a0, 2.2));
    const sun = new T.DirectionalLight(0xffffff, 1.6);
    sun.position.set(-20, 40, 30);
    this.scene.add(sun);
    this.content = new T.Group();
    this.scene.add(this.content);
    const canvas = r.domElement;
    canvas.setAttribute("role", "img");
    canvas.setAttribute("data-testid", `${this.host.id}-canvas`);
    this.host.replaceChildren(canvas);
    this.host.dataset.renderer = "webgl";
    this.interact(canvas);
    new ResizeObserver(() => this.draw()).observe(this.host);
    this.update();
  }

  fail(message) {
    this.failed = message;
    this.host.dataset.renderer = "none";
    this.host.replaceChildren(el("p", { class: "muted small", "data-testid": `${this.host.id}-fallback`, text: message }));
  }

  interact(canvas) {
    let drag = null;
    canvas.addEventListener("pointerdown", (e) => { drag = { x: e.clientX, y: e.clientY }; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("pointermove", (e) => {
      if (!drag) return;
      this.orbit.theta -= (e.clientX - drag.x) * 0.01;
      this.orbit.phi = Math.max(0.15, Math.min(1.5, this.orbit.phi - (e.clientY - drag.y) * 0.01));
      drag = { x: e.clientX, y: e.clientY };
      this.draw();
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      if (this.orbit.radius) this.orbit.radius = Math.max(4, this.orbit.radius * (e.deltaY > 0 ? 1.12 : 0.89));
      this.draw();
    }, { passive: false });
  }

  material(colour, { ghost = false, unlit = false } = {}) {
    const key = `${colour}:${ghost}:${unlit}`;
    let m = this.materials.get(key);
    if (!m) {
      const T = three;
      m = unlit
        ? new T.MeshBasicMaterial({ color: colour })
        : new T.MeshLambertMaterial({ color: colour, transparent: ghost, opacity: ghost ? 0.28 : 1, depthWrite: !ghost });
      this.materials.set(key, m);
    }
    return m;
  }

  geometry(key, make) {
    let g = this.geometries.get(key);
    if (!g) {
      g = make();
      this.geometries.set(key, g);
    }
    return g;
  }

  // Rebuild the scene from the board (at the next frame, once however many changes come).
  update() {
    if (!this.renderer || this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => { this.pending = false; this.rebuild(); });
  }

  rebuild() {
    const T = three, b = this.board;
    this.content.clear();
    if (!b.program) {
      this.draw();
      return;
    }
    const [W, H] = b.program.board_studs || [32, 32];
    const plate = new T.Mesh(
      this.geometry(`plate:${W}:${H}`, () => new T.BoxGeometry(W * STUD, 0.4, H * STUD)),
      this.material(0xc9ced6),
    );
    plate.position.set(W / 2, -0.2, -H / 2);
    this.content.add(plate);
    const box = new T.Box3();
    const knobGeo = this.geometry("knob", () => new T.CylinderGeometry(KNOB_R, KNOB_R, KNOB_H, 14));
    let meshes = 0;
    const shown = [...b.bricks.values()].filter((brick) => b.shown(brick));
    const withKnobs = shown.length <= 600;
    for (const brick of shown) {
      const [x, y] = brick.at || [0, 0];
      const highlight = brick.id === b.highlighted;
      let colour = COLOURS[brick.status] ?? COLOURS.pending;
      if (brick.repaired) colour = REPAIRED;
      if (b.view.colour === "load" && typeof brick.load === "number") colour = new T.Color(loadCss(brick.load)).getHex();
      const ghost = brick.status === "pending" || brick.status === "removed";
      const mat = highlight ? this.material(HIGHLIGHT, { unlit: true }) : this.material(colour, { ghost });
      const geo = this.geometry(`brick:${brick.w}:${brick.h}`, () => new T.BoxGeometry(brick.w - 0.04, HEIGHT - 0.02, brick.h - 0.04));
      const mesh = new T.Mesh(geo, mat);
      const cy = (brick.layer - 1) * HEIGHT + HEIGHT / 2;
      mesh.position.set(x + brick.w / 2, cy, -(y + brick.h / 2));
      mesh.userData.brick = brick.id;
      this.content.add(mesh);
      meshes++;
      if (!ghost) box.expandByObject(mesh);
      else box.expandByPoint(mesh.position);
      if (withKnobs && !ghost) {
        for (let i = 0; i < brick.w; i++) {
          for (let j = 0; j < brick.h; j++) {
            const knob = new T.Mesh(knobGeo, mat);
            knob.position.set(x + i + 0.5, brick.layer * HEIGHT + KNOB_H / 2, -(y + j + 0.5));
            this.content.add(knob);
          }
        }
      }
    }
    if (box.isEmpty()) box.setFromObject(plate);
    const centre = box.getCenter(new T.Vector3());
    const size = box.getSize(new T.Vector3()).length();
    const fresh = !this.target || this.programShown !== b.program;
    this.target = centre;
    if (fresh || !this.orbit.radius) this.orbit.radius = Math.max(8, size * 1.5);
    this.programShown = b.program;
    this.host.dataset.meshes = String(meshes);
    this.host.dataset.highlight = b.highlighted && shown.some((s) => s.id === b.highlighted) ? b.highlighted : "";
    this.draw();
  }

  draw() {
    if (!this.renderer || !this.target) return;
    const w = Math.max(200, this.host.clientWidth || 400), h = Math.round(w * 0.7);
    this.renderer.setSize(w, h, true);
    this.camera.aspect = w / h;
    const { theta, phi, radius } = this.orbit;
    const t = this.target;
    this.camera.position.set(
      t.x + radius * Math.sin(phi) * Math.sin(theta),
      t.y + radius * Math.cos(phi),
      t.z + radius * Math.sin(phi) * Math.cos(theta),
    );
    this.camera.lookAt(t);
    this.camera.updateProjectionMatrix();
    this.renderer.render(this.scene, this.camera);
    this.frames++;
    this.host.dataset.frames = String(this.frames);
  }
}

function loadCss(load) {
  // the board's loadColour, as three.js reads a colour (hsl with commas)
  const t = Math.max(0, Math.min(1, Number(load) || 0));
  return `hsl(${Math.round(120 * (1 - t))}, 70%, 45%)`;
}
