// The defect table of the selected job: one row per defect, with its frame as a thumbnail
// that links to the full frame (GET /defects/{id}/frame.jpg), its measured values in words,
// and what its action did (pressed again: seated or still loose, paused, ...: defect-text.js).

import { api } from "./api.js";
import { renderBoardSoon } from "./board.js";
import { $, debounce, el } from "./dom.js";
import { defectOutcome, fmtMeasured } from "./defect-text.js";
import { fmtTime } from "./format.js";
import { state } from "./state.js";

let pendingSteps = new Set(); // steps whose defect's action has no outcome yet

function emptyDefectRow() {
  return el("tr", { class: "empty" }, el("td", { colspan: "8", class: "muted", text: "no defects" }));
}

export function clearDefects() {
  $("#defect-rows").replaceChildren(emptyDefectRow());
}

// Reloads the table from GET /jobs/{id}/defects; a failed request leaves it as it is.
export async function refreshDefects() {
  const id = state.selected;
  if (!id) return;
  let r, steps;
  try {
    [r, steps] = await Promise.all([api(`/jobs/${id}/defects`), api(`/jobs/${id}/steps`)]);
  } catch {
    return;
  }
  if (state.selected !== id) return;
  const items = [...r.items].sort((a, b) => Date.parse(a.t) - Date.parse(b.t));
  const outcomes = items.map((d, i) => defectOutcome(d, items.slice(i + 1), steps.items, state.job));
  pendingSteps = new Set(items.filter((d, i) => outcomes[i].pending).map((d) => d.step_id));
  const rows = items.map((d, i) => {
    const outcome = outcomes[i];
    // focusable: Enter or Space on a row does what its click does (board.initDefectClicks)
    return el("tr", { class: `defect k-${d.kind}`, tabindex: "0", title: "click or Enter: show this brick on the board", dataset: { defect: String(d.id), kind: d.kind, brick: d.brick } },
      el("td", {}, d.frame_url
        ? el("a", { href: d.frame_url, target: "_blank", rel: "noopener" },
          el("img", { src: d.frame_url, alt: `frame showing the ${d.kind} brick ${d.brick}`, loading: "lazy", class: "thumb" }))
        : el("span", { class: "muted", text: "–" })),
      el("td", {}, el("span", { class: `badge d-${d.kind}`, text: d.kind.replace("_", " ") })),
      el("td", { text: d.brick }),
      el("td", { class: "mono", text: d.step_id ?? "–" }),
      el("td", { class: "small", text: fmtMeasured(d.values), title: JSON.stringify(d.values) }),
      el("td", { class: `outcome ${outcome.cls}`, "data-testid": "defect-outcome", text: outcome.text }),
      el("td", { text: d.message ?? "" }),
      el("td", { text: typeof d.t === "number" ? new Date(d.t * 1000).toLocaleTimeString() : fmtTime(d.t) }));
  });
  $("#defect-rows").replaceChildren(...(rows.length ? rows : [emptyDefectRow()]));
  renderBoardSoon();
}
export const refreshDefectsSoon = debounce(refreshDefects, 250);

// A step_finished event: the table again when it ends a step a defect row waits on (or any
// step, after a pause: the job went on).
export function defectsOnStepFinished() {
  if (pendingSteps.size) refreshDefectsSoon();
}
