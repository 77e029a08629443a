// The defect table of the selected job: one row per defect, with its frame as a thumbnail
// that links to the full frame (GET /defects/{id}/frame.jpg).

import { api } from "./api.js";
import { renderBoardSoon } from "./board.js";
import { $, debounce, el } from "./dom.js";
import { fmtTime, fmtValues } from "./format.js";
import { state } from "./state.js";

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
  let r;
  try {
    r = await api(`/jobs/${id}/defects`);
  } catch {
    return;
  }
  if (state.selected !== id) return;
  const rows = r.items.map((d) => {
    return el("tr", { class: `defect k-${d.kind}`, dataset: { defect: String(d.id), kind: d.kind, brick: d.brick } },
      el("td", {}, d.frame_url
        ? el("a", { href: d.frame_url, target: "_blank", rel: "noopener" },
          el("img", { src: d.frame_url, alt: `frame showing the ${d.kind} brick ${d.brick}`, loading: "lazy", class: "thumb" }))
        : el("span", { class: "muted", text: "–" })),
      el("td", {}, el("span", { class: `badge d-${d.kind}`, text: d.kind.replace("_", " ") })),
      el("td", { text: d.brick }),
      el("td", { class: "mono", text: d.step_id ?? "–" }),
      el("td", { class: "mono small", text: fmtValues(d.values) }),
      el("td", { text: d.action ?? "–" }),
      el("td", { text: d.message ?? "" }),
      el("td", { text: typeof d.t === "number" ? new Date(d.t * 1000).toLocaleTimeString() : fmtTime(d.t) }));
  });
  $("#defect-rows").replaceChildren(...(rows.length ? rows : [emptyDefectRow()]));
  renderBoardSoon();
}
export const refreshDefectsSoon = debounce(refreshDefects, 250);
