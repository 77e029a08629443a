// The live board view: an SVG top view of the selected job's board, one rectangle per brick,
// coloured by its status as the job's events arrive (see docs/dashboard.md for the legend).

import { $, el, svg } from "./dom.js";

let program = null; // the selected job's Program (GET /jobs/{id}/program)
let bricks = new Map(); // brick id -> {id, type, at, rot, w, h, layer, status, repaired}
let currentBrick = null; // the brick of the step running now
let calibration = null; // the board's latest calibration event (the plate's estimated error)

// Forget the board (a job is being selected): it shows "Select a job" until loadProgram.
export function resetBoard() {
  program = null;
  bricks = new Map();
  currentBrick = null;
  calibration = null;
}

// A calibration event: the board plate's estimated pose error (robot frame: mm, degrees).
export function applyCalibration(d) {
  if (d.plate === "board") calibration = d;
}

// The estimated plate over the nominal one: the plate turned by the estimated yaw about its
// origin and shifted by the estimated error (the robot-frame shift turned into the board
// frame by the board's calibrated yaw), drawn to scale as a dashed outline.
function estimatedPlate(W, H, U) {
  const yaw0 = ((program.board_pose && program.board_pose.yaw_deg) || 0) * Math.PI / 180;
  const c = Math.cos(-yaw0), s = Math.sin(-yaw0);
  const bx = c * calibration.dx_mm - s * calibration.dy_mm;
  const by = s * calibration.dx_mm + c * calibration.dy_mm;
  const mm = U / 8; // viewBox units per mm (a stud is 8 mm)
  const fmt = (v, n) => (v >= 0 ? "+" : "−") + Math.abs(v).toFixed(n);
  const label = `estimated plate: Δx ${fmt(calibration.dx_mm, 2)} mm, Δy ${fmt(calibration.dy_mm, 2)} mm, ` +
    `yaw ${fmt(calibration.yaw_deg, 2)}° from ${calibration.peeks} peeks`;
  const g = svg("g", {
    class: "plate-estimate", "data-testid": "plate-estimate",
    transform: `translate(${bx * mm} ${-by * mm}) rotate(${-calibration.yaw_deg} 0 ${H * U})`,
  });
  g.append(svg("title", {}, label));
  g.append(svg("rect", { x: 0, y: 0, width: W * U, height: H * U }));
  return [g, svg("text", { x: 0, y: -1.5, class: "estimate-label" }, label)];
}

// [studs along x, studs along y] of a brick type such as "2x4" turned by rot degrees.
function brickSize(type, rot) {
  const m = /(\d+)\s*x\s*(\d+)/i.exec(type || "");
  const a = m ? Number(m[1]) : 1, b = m ? Number(m[2]) : 1;
  return Number(rot) % 180 === 90 ? [b, a] : [a, b];
}

// The bricks of a program, all pending (all placed in a disassembly), before any event.
export function loadProgram(p) {
  program = p;
  bricks = new Map();
  const initial = p.mode === "disassemble" ? "placed" : "pending";
  for (const step of p.steps || []) {
    if (bricks.has(step.brick)) continue;
    const [w, h] = brickSize(step.brick_type, step.rot);
    bricks.set(step.brick, {
      id: step.brick, type: step.brick_type, at: step.at, rot: step.rot, w, h,
      layer: step.at ? step.at[2] : 1, status: initial,
    });
  }
}

export function setCurrentBrick(id) {
  currentBrick = id;
}

// A defect event's brick turns red.
export function markDefective(id) {
  const brick = bricks.get(id);
  if (brick) brick.status = "defective";
}

function stepById(stepId, index) {
  const steps = (program && program.steps) || [];
  if (typeof index === "number" && steps[index] && steps[index].id === stepId) return steps[index];
  return steps.find((s) => s.id === stepId);
}

// A step_finished event: a place on the board places its brick, a pick from the board in a
// disassembly removes it.
export function applyStepFinished(d) {
  const brick = bricks.get(d.brick);
  if (!brick || !d.ok) return;
  const step = stepById(d.step_id, d.index);
  const onBoard = !step || !step.target || step.target.frame === "board";
  if (d.step_kind === "place" && onBoard && brick.status !== "defective") brick.status = "placed";
  // an inspect that passes after a defect (a loose brick pressed again): seated after all
  if (d.step_kind === "inspect" && brick.status === "defective") {
    brick.status = "placed";
    brick.repaired = true;
  }
  if (d.step_kind === "pick" && onBoard && program.mode === "disassemble") {
    brick.status = brick.status === "defective" ? "defective" : "removed";
  }
}

let boardFrame = null;
// renderBoard at the next animation frame, once however many events arrive before it.
export function renderBoardSoon() {
  if (boardFrame === null) boardFrame = requestAnimationFrame(() => { boardFrame = null; renderBoard(); });
}

// Draws #board; its data-placed, data-defective and data-pending count the bricks.
export function renderBoard() {
  const host = $("#board");
  if (!program) {
    host.replaceChildren(el("p", { class: "muted", text: "Select a job to see its build." }));
    return;
  }
  const [W, H] = program.board_studs || [32, 32];
  const U = 10; // viewBox units per stud
  const M = 14; // margin for the axis labels
  const root = svg("svg", {
    viewBox: `${-M} ${-6} ${W * U + M + 8} ${H * U + M + 6}`, class: "board-svg", role: "img",
    "aria-labelledby": "board-title",
  });
  const counts = { pending: 0, placed: 0, defective: 0, removed: 0 };
  for (const b of bricks.values()) counts[b.status] = (counts[b.status] || 0) + 1;
  root.append(svg("title", { id: "board-title" },
    `Board ${W} x ${H} studs: ${counts.placed} placed, ${counts.defective} defective, ` +
    `${counts.pending} pending` + (counts.removed ? `, ${counts.removed} removed` : "")));
  root.append(svg("rect", { x: 0, y: 0, width: W * U, height: H * U, class: "plate" }));
  const grid = svg("g", { class: "grid" });
  for (let i = 0; i <= W; i++) {
    grid.append(svg("line", { x1: i * U, y1: 0, x2: i * U, y2: H * U, class: i % 8 ? "minor" : "major" }));
  }
  for (let j = 0; j <= H; j++) {
    grid.append(svg("line", { x1: 0, y1: j * U, x2: W * U, y2: j * U, class: j % 8 ? "minor" : "major" }));
  }
  root.append(grid);
  const axes = svg("g", { class: "axes" });
  for (let i = 0; i <= W; i += 8) axes.append(svg("text", { x: i * U, y: H * U + 10, "text-anchor": "middle" }, i));
  for (let j = 0; j <= H; j += 8) axes.append(svg("text", { x: -3, y: (H - j) * U + 3, "text-anchor": "end" }, j));
  root.append(axes);
  if (calibration) root.append(...estimatedPlate(W, H, U));

  const sorted = [...bricks.values()].sort((a, b) => a.layer - b.layer);
  const layers = new Set(sorted.map((b) => b.layer));
  const g = svg("g", { class: "bricks" });
  for (const b of sorted) {
    const [x, y] = b.at || [0, 0];
    const inset = 0.8 + Math.min(2.2, (b.layer - 1) * 0.6); // higher layers a little smaller
    const px = x * U + inset, py = (H - y - b.h) * U + inset;
    const pw = b.w * U - 2 * inset, ph = b.h * U - 2 * inset;
    const current = b.id === currentBrick;
    const group = svg("g", {
      class: `brick ${b.status}${b.repaired ? " repaired" : ""}${current ? " current" : ""}`,
      "data-brick": b.id, "data-status": b.status, "data-layer": b.layer,
      "data-repaired": b.repaired ? "true" : null,
    });
    const note = b.repaired ? " (repaired after a defect)" : "";
    group.append(svg("title", {}, `${b.id}: ${b.type} at [${(b.at || []).join(", ")}] rot ${b.rot} · ${b.status}${note}`));
    group.append(svg("rect", { x: px, y: py, width: pw, height: ph, rx: 1.5 }));
    if (pw * ph < 6000) {
      for (let i = 0; i < b.w; i++) {
        for (let j = 0; j < b.h; j++) {
          group.append(svg("circle", { cx: (x + i + 0.5) * U, cy: (H - y - j - 0.5) * U, r: 2.6, class: "knob" }));
        }
      }
    }
    if (layers.size > 1 || b.layer > 1) {
      const fs = Math.min(7, Math.max(4, Math.min(pw, ph) * 0.55));
      group.append(svg("text", {
        x: px + pw / 2, y: py + ph / 2 + fs * 0.35, "text-anchor": "middle", "font-size": fs, class: "lbl",
      }, `L${b.layer}`));
    }
    g.append(group);
  }
  root.append(g);
  host.replaceChildren(root);
  host.dataset.placed = String(counts.placed);
  host.dataset.defective = String(counts.defective);
  host.dataset.pending = String(counts.pending);
  if (calibration) {
    host.dataset.calibration = [calibration.dx_mm, calibration.dy_mm, calibration.yaw_deg]
      .map((v) => v.toFixed(3)).join(",");
  } else delete host.dataset.calibration;
}
