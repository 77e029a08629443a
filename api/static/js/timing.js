// Where a job's time went (GET /jobs/{id}/timing, docs/api.md): one bar per brick, split by
// phase, with the job's seconds a brick, its motion-limited bound and perception's share.

import { api } from "./api.js";
import { $, debounce } from "./dom.js";

const PHASES = ["travel", "approach", "lift", "press", "twist", "inspect", "frames",
  "perception", "controller", "other"];
const COLOURS = {
  travel: "#4e79a7", approach: "#76b7b2", lift: "#59a14f", press: "#e15759", twist: "#f28e2b",
  inspect: "#b07aa1", frames: "#edc948", perception: "#ff9da7", controller: "#9c755f",
  other: "#bab0ac",
};

function el(tag, attrs = {}, text = "") {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text) node.textContent = text;
  return node;
}

// Draws the timing of job `id` into #timing (nothing if the page has no such element).
export async function renderTiming(id) {
  const box = $("#timing");
  if (!box || !id) return;
  let t;
  try {
    t = await api(`/jobs/${id}/timing`);
  } catch {
    return; // the job is gone or the service is away: the next refresh tries again
  }
  box.replaceChildren();
  const bricks = t.per_brick || [];
  if (!bricks.length) {
    box.append(el("p", { class: "muted" }, "No step finished yet."));
    return;
  }
  const perBrick = t.per_brick_s === null ? "–" : `${t.per_brick_s.toFixed(2)} s a brick`;
  // a simulated cell at another time scale: its bound is the real arm's, so no ratio to it
  const bound = t.ratio !== null ? ` · ${t.ratio.toFixed(2)}× the motion-limited bound`
    : t.time_scale && t.bound_seconds !== null
      ? ` · simulated at ${t.time_scale}× speed (the bound, ${t.bound_seconds.toFixed(1)} s, is at 1×)`
      : "";
  const share = t.perception_share === null ? ""
    : ` · perception ${(100 * t.perception_share).toFixed(1)} %`;
  box.append(el("p", { class: "small", "data-testid": "timing-summary" },
    `${perBrick}${bound}${share}`));
  const longest = Math.max(...bricks.map((b) => b.seconds), 1e-9);
  const list = el("ul", { class: "timing-bars", "data-testid": "timing-bars" });
  for (const b of bricks) {
    const row = el("li", { "data-brick": b.brick, title: PHASES.filter((p) => b.phases[p])
      .map((p) => `${p} ${b.phases[p].toFixed(2)} s`).join(", ") });
    row.style.cssText = "display:flex;align-items:center;gap:.5em;list-style:none";
    row.append(el("span", { class: "small" }, `${b.brick} ${b.seconds.toFixed(1)} s`));
    const bar = el("span", { class: "timing-bar", role: "img",
      "aria-label": `${b.brick}: ${b.seconds.toFixed(2)} s` });
    bar.style.cssText = `display:flex;height:.9em;width:${(100 * b.seconds) / longest}%`;
    for (const p of PHASES) {
      if (!b.phases[p]) continue;
      const part = el("span", { "data-phase": p });
      part.style.cssText = `background:${COLOURS[p]};flex:${b.phases[p]} 0 0`;
      bar.append(part);
    }
    row.append(bar);
    list.append(row);
  }
  box.append(list);
  const legend = el("p", { class: "small legend" });
  for (const p of PHASES) {
    const sw = el("span", { class: "sw" });
    sw.style.background = COLOURS[p];
    legend.append(sw, document.createTextNode(`${p} `));
  }
  box.append(legend);
}

export const renderTimingSoon = debounce(renderTiming, 1000);
