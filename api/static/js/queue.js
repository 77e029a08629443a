// The queue (in run order) and the 20 newest jobs, optionally filtered by state; a click on
// one selects it. With nothing selected yet the newest job is selected.

import { api } from "./api.js";
import { setCellOffline } from "./cell.js";
import { $, badge, el } from "./dom.js";
import { bricksText, fmtTime, shortId } from "./format.js";
import { state } from "./state.js";

// selection.js's selectJob, given by initQueue (selection.js draws on this module, so it is
// passed in rather than imported).
let selectJob = () => {};

function jobItem(job, position) {
  const selected = job.id === state.selected;
  // the selected job's bricks as its panel shows them (job.js: one source)
  const shown = selected && state.job && state.job.id === job.id ? state.job : job;
  return el("li", {},
    el("button", {
      type: "button", class: "job-item", "aria-current": selected ? "true" : null,
      dataset: { job: job.id, state: job.state }, onclick: () => selectJob(job.id),
      title: job.id,
    },
    position ? el("span", { class: "pos", text: `#${position}` }) : null,
    el("span", { class: "name", text: job.plan || "(unnamed)" }),
    el("span", { class: "jid", text: shortId(job.id) }),
    badge(job.state),
    el("span", { class: "mini", text: `${bricksText(shown)} bricks` }),
    el("span", { class: "when", text: fmtTime(job.created_at) })));
}

// Marks job id as the current one in both lists (until they are next redrawn).
export function markSelected(id) {
  for (const b of document.querySelectorAll(".job-item")) {
    b.setAttribute("aria-current", b.dataset.job === id ? "true" : "false");
  }
}

// Redraws both lists from GET /queue and GET /jobs; the service unreachable shows in the header.
export async function refreshLists() {
  const filter = $("#job-filter").value;
  const qs = new URLSearchParams({ limit: "20", offset: "0" });
  if (filter) qs.set("state", filter);
  try {
    const [queue, jobs] = await Promise.all([api("/queue"), api(`/jobs?${qs}`)]);
    const q = $("#queue");
    q.replaceChildren(...(queue.items.length
      ? queue.items.map((j, i) => jobItem(j, j.queue_position ?? i + 1))
      : [el("li", { class: "muted", text: "empty" })]));
    const list = $("#jobs");
    list.replaceChildren(...(jobs.items.length
      ? jobs.items.map((j) => jobItem(j))
      : [el("li", { class: "muted", text: "none yet" })]));
    if (jobs.total > jobs.items.length) {
      list.append(el("li", { class: "muted small", text: `${jobs.items.length} of ${jobs.total}` }));
    }
    if (!state.selected && jobs.items.length && !filter) selectJob(jobs.items[0].id);
  } catch (err) {
    if (err.status === 0) setCellOffline(err.message);
  }
}

export function initQueue(select) {
  selectJob = select;
  $("#job-filter").addEventListener("change", refreshLists);
}
