// The selected job's panel head: state badge, Pause / Resume / Cancel (each enabled only in
// the states it applies to), progress bars for bricks and steps, times and defect counts, and
// the job's files (its recording, its defects as CSV, its video once it has finished). The
// bricks done shown here are the ones its row in the job lists shows (bricksText: one source).

import { API, api, postJson } from "./api.js";
import { $, debounce, el, toast } from "./dom.js";
import { bricksText, fmtDuration, fmtTime, shortId } from "./format.js";
import { refreshLists } from "./queue.js";
import { showSubmitted } from "./submit.js";
import { state, TERMINAL } from "./state.js";
import { renderTimingSoon } from "./timing.js";

// Reloads state.job from GET /jobs/{id} and redraws; a 404 (the job deleted) is a toast.
export async function refreshJob() {
  const id = state.selected;
  if (!id) return;
  try {
    const job = await api(`/jobs/${id}`);
    if (state.selected !== id) return;
    state.job = job;
    renderJob();
  } catch (err) {
    if (err.status === 404) toast(`Job ${shortId(id)} no longer exists`);
  }
}
export const refreshJobSoon = debounce(refreshJob, 150);

function setBar(bar, done, total) {
  const pct = total ? Math.min(100, Math.round((100 * done) / total)) : 0;
  bar.style.width = `${pct}%`;
  bar.setAttribute("aria-valuenow", String(pct));
  bar.setAttribute("aria-valuetext", `${done} of ${total}`);
}

// The selected job's row in the job lists, redrawn with the panel's job.
function syncListRows(job) {
  for (const row of document.querySelectorAll(`.job-item[data-job="${CSS.escape(job.id)}"]`)) {
    const mini = row.querySelector(".mini");
    if (mini) mini.textContent = `${bricksText(job)} bricks`;
  }
}

// Its recording, its defects (CSV) and, once it has finished, its video (GET .../timelapse:
// made on the first request, kept after).
function renderFiles(job) {
  const base = `${API}/jobs/${encodeURIComponent(job.id)}`;
  const links = [
    el("a", { href: `${base}/recording.mcap`, download: `${job.id}.mcap`, text: "recording (MCAP)" }),
    el("a", { href: `${base}/defects?format=csv`, download: `${job.id}-defects.csv`, text: "defects (CSV)" }),
  ];
  if (TERMINAL.has(job.state)) {
    links.push(el("a", { href: `${base}/timelapse`, target: "_blank", rel: "noopener", "data-testid": "timelapse-link", text: "video (WebM)" }));
  }
  const box = $("#job-files");
  if (box.dataset.for === `${job.id}:${job.state}`) return;
  box.dataset.for = `${job.id}:${job.state}`;
  box.replaceChildren("Files: ", ...links.flatMap((a, i) => (i ? [" · ", a] : [a])));
  box.hidden = false;
}

// Draws state.job (nothing until it is loaded).
export function renderJob() {
  const job = state.job;
  if (!job) return;
  const p = job.progress || {};
  const st = $("#job-state");
  st.hidden = false;
  st.textContent = job.state;
  st.className = `badge s-${job.state}`;
  $("#job-title").textContent = `${job.plan || ""} · ${shortId(job.id)}`;
  $("#job-title").title = job.id;
  const when = [`created ${fmtTime(job.created_at)}`];
  if (job.started_at) when.push(`started ${fmtTime(job.started_at)}`);
  if (job.finished_at) when.push(`finished ${fmtTime(job.finished_at)}`);
  if (job.queue_position) when.push(`queue position ${job.queue_position}`);
  $("#job-reason").textContent = (job.reason ? `${job.reason} · ` : "") + when.join(" · ");
  showSubmitted(job);
  $("#bricks-text").textContent = bricksText(job);
  syncListRows(job);
  renderFiles(job);
  $("#steps-text").textContent = `${p.steps_done ?? 0} / ${p.steps_total ?? 0}`;
  setBar($("#bricks-bar"), p.bricks_done ?? 0, p.bricks_total ?? 0);
  setBar($("#steps-bar"), p.steps_done ?? 0, p.steps_total ?? 0);
  $("#bricks-bar").parentElement.dataset.state = job.state;
  const cur = p.current_step;
  $("#current-step").textContent = cur === null || cur === undefined ? "–"
    : typeof cur === "object" ? (cur.id || cur.step_id || JSON.stringify(cur)) : String(cur);
  $("#elapsed").textContent = fmtDuration(p.elapsed_s);
  $("#remaining").textContent = TERMINAL.has(job.state) ? "–" : fmtDuration(p.remaining_s);
  const d = job.defects || {};
  const counts = ["loose", "misplaced", "pick_failed", "place_failed"]
    .filter((k) => d[k]).map((k) => `${d[k]} ${k.replace("_", " ")}`);
  $("#defect-counts").textContent = counts.length ? counts.join(", ") : "none";
  $("#pause").disabled = job.state !== "running";
  $("#resume").disabled = !["paused", "interrupted"].includes(job.state);
  $("#cancel").disabled = !["queued", "running", "paused", "interrupted"].includes(job.state);
  renderTimingSoon(job.id);
}

// POST /jobs/{id}/pause|resume|cancel (cancel asks first); a refusal is a toast.
async function control(action) {
  const id = state.selected;
  if (!id) return;
  if (action === "cancel" && !window.confirm(`Cancel job ${shortId(id)}?`)) return;
  for (const b of ["#pause", "#resume", "#cancel"]) $(b).disabled = true;
  try {
    state.job = await postJson(`/jobs/${id}/${action}`, {});
    toast(`${action} requested for job ${shortId(id)}`, "info");
  } catch (err) {
    toast(err.message);
  }
  renderJob();
  refreshJobSoon();
  refreshLists();
}

export function initJobControls() {
  $("#pause").addEventListener("click", () => control("pause"));
  $("#resume").addEventListener("click", () => control("resume"));
  $("#cancel").addEventListener("click", () => control("cancel"));
}
