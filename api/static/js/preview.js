// The Validate preview: the validated plan's program on a board and in 3D (the same views as
// the selected job's, every brick "planned"), with the dry run's estimated run time and its
// reach check against the cell's limits when the answer has them (docs/api.md: estimate,
// reach), and the highest stud load of its presses (loads).

import { Board } from "./board.js";
import { $, el } from "./dom.js";
import { fmtDuration } from "./format.js";
import { View3D } from "./view3d.js";

let board = null;
let view = null;

function ensure() {
  if (!board) {
    board = new Board($("#preview-board"), $("#preview-board-tools"), { preview: true });
    view = new View3D($("#preview3d"), board);
  }
}

export function hidePreview() {
  $("#preview").hidden = true;
}

function fact(dt, dd, testid) {
  return [el("dt", { text: dt }), el("dd", { text: dd, "data-testid": testid })];
}

// r: the 200 answer of POST /plans/validate?program=true.
export function showPreview(r) {
  ensure();
  const box = $("#preview");
  const facts = [];
  facts.push(...fact("Bricks", `${r.bricks} (${r.steps} steps)`));
  if (typeof r.travel_mm === "number") facts.push(...fact("Travel", `${(r.travel_mm / 1000).toFixed(2)} m`));
  const est = r.estimate;
  if (est && typeof est.seconds === "number") {
    facts.push(...fact("Run time", `≈ ${fmtDuration(est.seconds)} (bound ${fmtDuration(est.bound_seconds)}, ` +
      `${est.per_brick_s.toFixed(1)} s a brick)`, "preview-estimate"));
  } else {
    facts.push(...fact("Run time", "not estimated by this service", "preview-estimate"));
  }
  const reach = r.reach;
  const list = $("#preview-reach");
  list.replaceChildren();
  if (reach && typeof reach.ok === "boolean") {
    facts.push(...fact("Reach", reach.ok ? `every pose within ${reach.reach_mm} mm` : `${reach.problems.length} step(s) out of reach (${reach.reach_mm} mm)`, "preview-reach-ok"));
    for (const p of (reach.problems || []).slice(0, 20)) list.append(el("li", { class: "bad small", text: p.message }));
    if ((reach.problems || []).length > 20) list.append(el("li", { class: "small muted", text: `… and ${reach.problems.length - 20} more` }));
  } else {
    facts.push(...fact("Reach", "not checked by this service", "preview-reach-ok"));
  }
  const loads = (r.loads || []).map((l) => l.load).filter((v) => typeof v === "number");
  if (loads.length) facts.push(...fact("Stud load", `highest ${(100 * Math.max(...loads)).toFixed(0)} % of capacity`));
  $("#preview-facts").replaceChildren(...facts);
  box.dataset.reach = reach && typeof reach.ok === "boolean" ? String(reach.ok) : "";
  box.hidden = false;
  if (r.program) {
    board.reset();
    board.loadProgram(r.program);
    board.render();
    view.start();
  } else {
    $("#preview-board").replaceChildren(el("p", { class: "muted small", text: "This service's answer has no program to preview." }));
  }
}
