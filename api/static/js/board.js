// The board views' model and the SVG top view. A Board holds one program's bricks and their
// status (from the job's events, or all planned in a Validate preview) and draws them:
// zoomed to the structure, a layer slider (the structure up to a layer, or that layer
// alone), each course drawn a little offset from the one below so that courses do not share
// one outline, layer labels that never overlap, a defective or repaired brick marked above
// every layer, a highlighted brick (a defect row clicked), and the colours by status or by
// the press's stud load (docs/dashboard.md). Listeners (the 3D view) hear every change.

import { $, el, svg } from "./dom.js";

const U = 10; // viewBox units per stud
const SHIFT = 0.22 * U; // each course drawn this far up and right of the one below
const PAD = 2; // studs of plate around the structure when zoomed to it

// [studs along x, studs along y] of a brick type such as "2x4" turned by rot degrees.
export function brickSize(type, rot) {
  const m = /(\d+)\s*x\s*(\d+)/i.exec(type || "");
  const a = m ? Number(m[1]) : 1, b = m ? Number(m[2]) : 1;
  return Number(rot) % 180 === 90 ? [b, a] : [a, b];
}

// A stud load (0: none, 1: the studs' capacity) as a colour, green to yellow to red.
export function loadColour(load) {
  const t = Math.max(0, Math.min(1, Number(load) || 0));
  return `hsl(${Math.round(120 * (1 - t))} 70% 45%)`;
}

export class Board {
  constructor(host, tools, { preview = false } = {}) {
    this.host = host; // where the SVG goes
    this.tools = tools; // where the layer slider and the view options go
    this.preview = preview; // a plan at Validate: every brick shown as planned
    this.listeners = [];
    this.view = { upTo: null, only: false, plate: false, colour: "status" };
    this.frame = null;
    this.reset();
  }

  reset() {
    this.program = null;
    this.bricks = new Map(); // id -> {id, type, at, rot, w, h, layer, status, repaired, load}
    this.currentBrick = null;
    this.calibration = null;
    this.highlighted = null;
    this.view.upTo = null;
    this.view.only = false;
  }

  // fn(board) after every render (the 3D view follows the same model).
  subscribe(fn) {
    this.listeners.push(fn);
  }

  get maxLayer() {
    let top = 0;
    for (const b of this.bricks.values()) top = Math.max(top, b.layer);
    return top;
  }

  get hasLoads() {
    for (const b of this.bricks.values()) if (typeof b.load === "number") return true;
    return false;
  }

  // The layers drawn now: [lowest, highest] (the slider's layer alone with "only").
  layerRange() {
    const top = this.maxLayer || 1;
    const upTo = Math.min(this.view.upTo ?? top, top);
    return this.view.only ? [upTo, upTo] : [1, upTo];
  }

  shown(b) {
    const [lo, hi] = this.layerRange();
    return b.layer >= lo && b.layer <= hi;
  }

  // The bricks of a program (GET /jobs/{id}/program, or a validated plan's): pending (placed
  // in a disassembly), "planned" in a preview. A place step's load (issue 29) is kept.
  loadProgram(p) {
    this.program = p;
    this.bricks = new Map();
    const initial = this.preview ? "planned" : p.mode === "disassemble" ? "placed" : "pending";
    for (const step of p.steps || []) {
      let brick = this.bricks.get(step.brick);
      if (!brick) {
        const [w, h] = brickSize(step.brick_type, step.rot);
        brick = {
          id: step.brick, type: step.brick_type, at: step.at, rot: step.rot, w, h,
          layer: step.at ? step.at[2] : 1, status: initial, load: null,
        };
        this.bricks.set(step.brick, brick);
      }
      if (step.kind === "place" && typeof step.load === "number") brick.load = step.load;
    }
    this.view.upTo = null;
    if (!this.hasLoads && this.view.colour === "load") this.view.colour = "status";
    this.renderTools();
  }

  applyCalibration(d) {
    if (d.plate === "board") this.calibration = d;
  }

  setCurrentBrick(id) {
    this.currentBrick = id;
  }

  // A defect event: its brick turns defective, but for a pick that failed before the brick
  // reached the board (an empty stock slot), which is marked on the brick still to place.
  markDefective(id, kind) {
    const brick = this.bricks.get(id);
    if (!brick) return;
    if (kind === "pick_failed" && (brick.status === "pending" || brick.status === "planned")) brick.pickFailed = true;
    else brick.status = "defective";
  }

  stepById(stepId, index) {
    const steps = (this.program && this.program.steps) || [];
    if (typeof index === "number" && steps[index] && steps[index].id === stepId) return steps[index];
    return steps.find((s) => s.id === stepId);
  }

  // A step_finished event: a place on the board places its brick, a pick from the board in a
  // disassembly removes it, an inspect that passes after a defect repairs it.
  applyStepFinished(d) {
    const brick = this.bricks.get(d.brick);
    if (!brick || !d.ok) return;
    const step = this.stepById(d.step_id, d.index);
    const onBoard = !step || !step.target || step.target.frame === "board";
    if (d.step_kind === "place" && onBoard && brick.status !== "defective") {
      brick.status = "placed";
      brick.pickFailed = false; // picked again after all (a refilled slot)
    }
    if (d.step_kind === "inspect" && brick.status === "defective") {
      brick.status = "placed";
      brick.repaired = true;
    }
    if (d.step_kind === "pick" && onBoard && this.program.mode === "disassemble") {
      brick.status = brick.status === "defective" ? "defective" : "removed";
    }
  }

  // Highlight a brick (a defect row clicked): the slider moves to show its layer.
  focus(id) {
    const brick = this.bricks.get(id);
    if (!brick) return false;
    this.highlighted = id;
    const [lo, hi] = this.layerRange();
    if (brick.layer < lo || brick.layer > hi) {
      this.view.upTo = brick.layer;
      this.syncTools();
    }
    this.render();
    return true;
  }

  renderSoon() {
    if (this.frame === null) this.frame = requestAnimationFrame(() => { this.frame = null; this.render(); });
  }

  // -- the controls -----------------------------------------------------------------------

  renderTools() {
    if (!this.tools) return;
    const top = this.maxLayer;
    const name = this.host.id;
    const slider = el("input", {
      type: "range", min: "1", max: String(Math.max(1, top)), step: "1", value: String(Math.max(1, top)),
      id: `${name}-layer`, "data-testid": `${name}-layer`, disabled: top <= 1,
      "aria-valuetext": "", oninput: (e) => { this.view.upTo = Number(e.target.value); this.syncTools(); this.render(); },
    });
    const only = el("input", {
      type: "checkbox", id: `${name}-only`, "data-testid": `${name}-only`, disabled: top <= 1,
      onchange: (e) => { this.view.only = e.target.checked; this.syncTools(); this.render(); },
    });
    const plate = el("input", {
      type: "checkbox", id: `${name}-plate`, checked: this.view.plate,
      onchange: (e) => { this.view.plate = e.target.checked; this.render(); },
    });
    const colour = el("select", {
      id: `${name}-colour`, "data-testid": `${name}-colour`, "aria-label": "colour the bricks by",
      onchange: (e) => { this.view.colour = e.target.value; this.render(); },
    },
    el("option", { value: "status", text: "colour: status" }),
    el("option", { value: "load", text: "colour: stud load", disabled: !this.hasLoads }));
    colour.value = this.view.colour;
    this.tools.replaceChildren(
      el("label", { class: "inline", for: slider.id }, "Layer "), slider,
      el("output", { id: `${name}-layer-out`, for: slider.id, class: "layer-out" }),
      el("label", { class: "inline small" }, only, " only this layer"),
      el("label", { class: "inline small" }, plate, " whole plate"),
      colour,
    );
    this.syncTools();
  }

  syncTools() {
    if (!this.tools) return;
    const name = this.host.id;
    const slider = this.tools.querySelector(`#${name}-layer`);
    const out = this.tools.querySelector(`#${name}-layer-out`);
    if (!slider) return;
    const top = this.maxLayer;
    const [lo, hi] = this.layerRange();
    slider.value = String(hi);
    const text = top <= 1 ? "1 layer" : lo === hi ? `layer ${hi} of ${top}` : hi === top ? `all ${top} layers` : `layers 1–${hi} of ${top}`;
    slider.setAttribute("aria-valuetext", text);
    out.textContent = text;
    const only = this.tools.querySelector(`#${name}-only`);
    if (only) only.checked = this.view.only;
  }

  // -- the SVG ------------------------------------------------------------------------------

  // The window shown, in studs: [x0, y0, x1, y1] (the structure and PAD around it, or the plate).
  window(W, H) {
    if (this.view.plate || !this.bricks.size) return [0, 0, W, H];
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (const b of this.bricks.values()) {
      const [x, y] = b.at || [0, 0];
      x0 = Math.min(x0, x); y0 = Math.min(y0, y);
      x1 = Math.max(x1, x + b.w); y1 = Math.max(y1, y + b.h);
    }
    x0 = Math.max(0, x0 - PAD); y0 = Math.max(0, y0 - PAD);
    x1 = Math.min(W, x1 + PAD); y1 = Math.min(H, y1 + PAD);
    const span = Math.max(x1 - x0, y1 - y0, 8); // square-ish, at least 8 studs
    const grow = (a0, a1, limit) => {
      let extra = span - (a1 - a0);
      let lo = a0 - Math.floor(extra / 2);
      lo = Math.max(0, Math.min(lo, limit - span));
      return [Math.max(0, lo), Math.min(limit, Math.max(0, lo) + span)];
    };
    [x0, x1] = grow(x0, x1, W);
    [y0, y1] = grow(y0, y1, H);
    return [x0, y0, x1, y1];
  }

  fill(b) {
    if (this.view.colour === "load" && typeof b.load === "number") return loadColour(b.load);
    return null; // the status's colour, from the style sheet
  }

  // The estimated plate over the nominal one (a calibration event), drawn to scale.
  estimatedPlate(W, H) {
    const cal = this.calibration;
    const yaw0 = ((this.program.board_pose && this.program.board_pose.yaw_deg) || 0) * Math.PI / 180;
    const c = Math.cos(-yaw0), s = Math.sin(-yaw0);
    const bx = c * cal.dx_mm - s * cal.dy_mm;
    const by = s * cal.dx_mm + c * cal.dy_mm;
    const mm = U / 8; // viewBox units per mm (a stud is 8 mm)
    const fmt = (v, n) => (v >= 0 ? "+" : "−") + Math.abs(v).toFixed(n);
    const label = `plate: Δx ${fmt(cal.dx_mm, 2)}, Δy ${fmt(cal.dy_mm, 2)} mm, ` +
      `yaw ${fmt(cal.yaw_deg, 2)}° (${cal.peeks} peeks)`;
    const g = svg("g", {
      class: "plate-estimate", "data-testid": "plate-estimate",
      transform: `translate(${bx * mm} ${-by * mm}) rotate(${-cal.yaw_deg} 0 ${H * U})`,
    });
    g.append(svg("title", {}, label));
    g.append(svg("rect", { x: 0, y: 0, width: W * U, height: H * U }));
    return [g, label];
  }

  // Draws the host; its data-placed, data-defective and data-pending count every brick (the
  // slider hides some from view, not from the counts), data-shown the bricks drawn.
  render() {
    const host = this.host;
    if (!this.program) {
      host.replaceChildren(el("p", { class: "muted", text: "Select a job to see its build." }));
      this.listeners.forEach((fn) => fn(this));
      return;
    }
    const [W, H] = this.program.board_studs || [32, 32];
    const [x0, y0, x1, y1] = this.window(W, H);
    const top = this.maxLayer || 1;
    const [lo, hi] = this.layerRange();
    const lift = (layer) => (this.view.only ? 0 : (layer - 1) * SHIFT);
    const M = 14; // margin for the axis labels
    const vx = x0 * U - M, vy = (H - y1) * U - 6 - (this.view.only ? 0 : (top - 1) * SHIFT);
    const vw = (x1 - x0) * U + M + 8 + (this.view.only ? 0 : (top - 1) * SHIFT);
    const vh = (y1 - y0) * U + M + 6 + (this.view.only ? 0 : (top - 1) * SHIFT);
    const titleId = `${host.id}-title`;
    const root = svg("svg", {
      viewBox: `${vx} ${vy} ${vw} ${vh}`, class: "board-svg", role: "img", "aria-labelledby": titleId,
    });
    const counts = { pending: 0, placed: 0, defective: 0, removed: 0, planned: 0 };
    for (const b of this.bricks.values()) counts[b.status] = (counts[b.status] || 0) + 1;
    const what = this.preview
      ? `${counts.planned} planned`
      : `${counts.placed} placed, ${counts.defective} defective, ${counts.pending} pending` +
        (counts.removed ? `, ${counts.removed} removed` : "");
    root.append(svg("title", { id: titleId },
      `Board ${W} x ${H} studs, studs x ${x0}–${x1}, y ${y0}–${y1} shown, ` +
      `${lo === hi ? `layer ${hi}` : `layers ${lo}–${hi}`} of ${top}: ${what}`));
    // the plate and its grid inside the window
    root.append(svg("rect", { x: x0 * U, y: (H - y1) * U, width: (x1 - x0) * U, height: (y1 - y0) * U, class: "plate" }));
    const span = Math.max(x1 - x0, y1 - y0);
    const tick = span <= 16 ? 2 : span <= 40 ? 4 : 8;
    const grid = svg("g", { class: "grid" });
    for (let i = x0; i <= x1; i++) {
      grid.append(svg("line", { x1: i * U, y1: (H - y1) * U, x2: i * U, y2: (H - y0) * U, class: i % 8 ? "minor" : "major" }));
    }
    for (let j = y0; j <= y1; j++) {
      grid.append(svg("line", { x1: x0 * U, y1: (H - j) * U, x2: x1 * U, y2: (H - j) * U, class: j % 8 ? "minor" : "major" }));
    }
    root.append(grid);
    const axes = svg("g", { class: "axes" });
    for (let i = Math.ceil(x0 / tick) * tick; i <= x1; i += tick) {
      axes.append(svg("text", { x: i * U, y: (H - y0) * U + 10, "text-anchor": "middle" }, i));
    }
    for (let j = Math.ceil(y0 / tick) * tick; j <= y1; j += tick) {
      axes.append(svg("text", { x: x0 * U - 3, y: (H - j) * U + 3, "text-anchor": "end" }, j));
    }
    root.append(axes);
    if (this.calibration) {
      const [g] = this.estimatedPlate(W, H);
      root.append(g);
    }

    // the layer below the one shown alone, as outlines to place it by
    if (this.view.only && hi > 1) {
      const ghosts = svg("g", { class: "ghosts" });
      for (const b of this.bricks.values()) {
        if (b.layer !== hi - 1) continue;
        const [x, y] = b.at || [0, 0];
        ghosts.append(svg("rect", { x: x * U + 0.8, y: (H - y - b.h) * U + 0.8, width: b.w * U - 1.6, height: b.h * U - 1.6, rx: 1.5 }));
      }
      root.append(ghosts);
    }

    const sorted = [...this.bricks.values()].filter((b) => this.shown(b)).sort((a, b) => a.layer - b.layer);
    const labelled = []; // label boxes already drawn (the highest layers' first)
    const labels = new Map();
    if (top > 1) {
      for (const b of [...sorted].reverse()) {
        const [x, y] = b.at || [0, 0];
        const pw = b.w * U - 1.6, ph = b.h * U - 1.6;
        const fs = Math.min(7, Math.max(4, Math.min(pw, ph) * 0.55));
        const cx = x * U + 0.8 + pw / 2 + lift(b.layer), cy = (H - y - b.h) * U + 0.8 + ph / 2 - lift(b.layer);
        const box = { x0: cx - fs, x1: cx + fs, y0: cy - fs * 0.6, y1: cy + fs * 0.6 };
        if (labelled.some((o) => box.x0 < o.x1 && o.x0 < box.x1 && box.y0 < o.y1 && o.y0 < box.y1)) continue;
        // a label under a higher brick drawn now would be hidden: leave it to the tooltip
        labelled.push(box);
        labels.set(b.id, { x: cx, y: cy + fs * 0.35, fs });
      }
    }
    const g = svg("g", { class: "bricks" });
    const marks = svg("g", { class: "marks", "data-testid": `${host.id}-marks` });
    for (const b of sorted) {
      const [x, y] = b.at || [0, 0];
      const d = lift(b.layer);
      const inset = 0.8;
      const px = x * U + inset + d, py = (H - y - b.h) * U + inset - d;
      const pw = b.w * U - 2 * inset, ph = b.h * U - 2 * inset;
      const current = b.id === this.currentBrick;
      const group = svg("g", {
        class: `brick ${b.status}${b.repaired ? " repaired" : ""}${current ? " current" : ""}` +
          `${b.id === this.highlighted ? " highlight" : ""}${b.layer < hi && !this.view.only ? " below" : ""}`,
        "data-brick": b.id, "data-status": b.status, "data-layer": b.layer,
        "data-repaired": b.repaired ? "true" : null,
        "data-load": typeof b.load === "number" ? b.load.toFixed(3) : null,
      });
      const note = b.repaired ? " (repaired after a defect)" : "";
      const load = typeof b.load === "number" ? ` · stud load ${(100 * b.load).toFixed(0)} %` : "";
      group.append(svg("title", {}, `${b.id}: ${b.type} at [${(b.at || []).join(", ")}] rot ${b.rot}, layer ${b.layer} · ${b.status}${note}${load}`));
      const fill = this.fill(b);
      const rect = svg("rect", { x: px, y: py, width: pw, height: ph, rx: 1.5 });
      if (fill) rect.style.fill = fill; // CSSOM: the CSP refuses style attributes
      group.append(rect);
      if (b.w * b.h <= 64) {
        for (let i = 0; i < b.w; i++) {
          for (let j = 0; j < b.h; j++) {
            group.append(svg("circle", { cx: (x + i + 0.5) * U + d, cy: (H - y - j - 0.5) * U - d, r: 2.6, class: "knob" }));
          }
        }
      }
      const lbl = labels.get(b.id);
      if (lbl) {
        group.append(svg("text", { x: lbl.x, y: lbl.y, "text-anchor": "middle", "font-size": lbl.fs, class: "lbl" }, `L${b.layer}`));
      }
      g.append(group);
      // a defective or repaired brick stays visible under the layers above it: its outline
      // and a badge drawn over every layer
      if (b.status === "defective" || b.repaired || b.pickFailed || b.id === this.highlighted) {
        const kind = b.id === this.highlighted ? "highlight"
          : b.status === "defective" ? "defective" : b.repaired ? "repaired" : "pick-failed";
        const mark = svg("g", { class: `mark ${kind}`, "data-mark-brick": b.id, "data-mark": kind });
        const what = { highlight: "selected", "pick-failed": "its pick failed: not on the board yet" }[kind] || kind;
        mark.append(svg("title", {}, `${b.id} (layer ${b.layer}): ${what}`));
        mark.append(svg("rect", { x: px - 1, y: py - 1, width: pw + 2, height: ph + 2, rx: 2 }));
        if (kind !== "highlight") {
          mark.append(svg("circle", { cx: px + pw, cy: py, r: 3.6 }));
          mark.append(svg("text", { x: px + pw, y: py + 2.2, "text-anchor": "middle" }, kind === "repaired" ? "✓" : "!"));
        }
        marks.append(mark);
      }
    }
    root.append(g, marks);
    if (this.calibration) {
      const [, label] = this.estimatedPlate(W, H);
      root.append(svg("text", { x: x0 * U, y: vy + 5, class: "estimate-label", "font-size": Math.min(5, (x1 - x0) * U / 48) }, label));
    }
    host.replaceChildren(root);
    host.dataset.placed = String(counts.placed);
    host.dataset.defective = String(counts.defective);
    host.dataset.pending = String(counts.pending);
    host.dataset.shown = String(sorted.length);
    host.dataset.layers = `${lo}-${hi}`;
    host.dataset.window = [x0, y0, x1, y1].join(",");
    if (this.highlighted) host.dataset.highlight = this.highlighted;
    else delete host.dataset.highlight;
    if (this.calibration) {
      host.dataset.calibration = [this.calibration.dx_mm, this.calibration.dy_mm, this.calibration.yaw_deg]
        .map((v) => v.toFixed(3)).join(",");
    } else delete host.dataset.calibration;
    this.listeners.forEach((fn) => fn(this));
  }
}

// -- the selected job's board ---------------------------------------------------------------

let jobBoard = null;
export function board() {
  if (!jobBoard) jobBoard = new Board($("#board"), $("#board-tools"));
  return jobBoard;
}

export const resetBoard = () => board().reset();
export const applyCalibration = (d) => board().applyCalibration(d);
export const loadProgram = (p) => board().loadProgram(p);
export const setCurrentBrick = (id) => board().setCurrentBrick(id);
export const markDefective = (id, kind) => board().markDefective(id, kind);
export const applyStepFinished = (d) => board().applyStepFinished(d);
export const renderBoardSoon = () => board().renderSoon();
export const renderBoard = () => board().render();

// A click on a defect row, or Enter or Space on the focused row, highlights its brick on
// the board and in the 3D view.
export function initDefectClicks() {
  const rows = $("#defect-rows");
  const select = (row) => {
    if (!row || !row.dataset.brick) return;
    for (const r of document.querySelectorAll("#defect-rows tr.selected")) r.classList.remove("selected");
    row.classList.add("selected");
    if (board().focus(row.dataset.brick)) $("#board").scrollIntoView({ block: "nearest" });
  };
  rows.addEventListener("click", (e) => {
    if (e.target.closest("a")) return; // the frame's link opens the frame
    select(e.target.closest("tr.defect"));
  });
  rows.addEventListener("keydown", (e) => {
    if (e.key !== "Enter" && e.key !== " ") return;
    if (!e.target.matches("tr.defect")) return; // the frame's link keeps its own Enter
    e.preventDefault(); // Space would scroll the page
    select(e.target);
  });
}
