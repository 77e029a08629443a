// The "Submit a plan" panel: pasted YAML or an uploaded file (any importable format), a dry
// run (Validate) or a job (Submit), and the plan's errors at their lines: a list of
// file:line:column messages over a line-numbered copy of the plan, a caret at each column.

import { api } from "./api.js";
import { cellQuery } from "./cells.js";
import { $, el, toast } from "./dom.js";
import { shortId } from "./format.js";
import { hidePreview, showPreview } from "./preview.js";
import { refreshLists } from "./queue.js";
import { selectJob } from "./selection.js";

let planFile = null; // {file, text}: the chosen file, shown read-only in the text box
let typedText = ""; // what was typed before a file replaced it, back when the file is cleared

// The request body: the file as multipart/form-data, or the text box as application/yaml.
function planBody() {
  if (planFile) {
    const form = new FormData();
    form.append("file", planFile.file, planFile.file.name);
    return { body: form, headers: {}, text: planFile.text, name: planFile.file.name };
  }
  const text = $("#plan-text").value;
  return { body: text, headers: { "Content-Type": "application/yaml" }, text, name: null };
}

let submitted = null; // {id, plan, at}: the job this panel last submitted, while its line shows

// The "Submitted: job ... is STATE" line, kept true: job.js calls it with every reading of the
// selected job; for another job it says when the submitted one was sent, not a stale state.
export function showSubmitted(job) {
  if (!submitted) return;
  const box = $("#plan-result");
  const head = `Submitted: job ${shortId(submitted.id)} (${submitted.plan})`;
  if (!job || job.id !== submitted.id) {
    box.className = "result";
    box.textContent = `${head} at ${submitted.at.toLocaleTimeString()}.`;
    return;
  }
  const finished = ["completed", "failed", "cancelled"].includes(job.state);
  box.className = job.state === "failed" ? "result bad" : "result ok";
  const ended = { completed: "has completed", failed: "has failed", cancelled: "was cancelled" };
  box.textContent = finished ? `${head} ${ended[job.state]}.`
    : `${head} is ${job.state}` + (job.queue_position ? `, position ${job.queue_position} in the queue.` : ".");
  box.dataset.job = job.id;
  box.dataset.state = job.state;
}

function clearPlanResult() {
  submitted = null;
  $("#plan-result").replaceChildren();
  $("#plan-result").className = "result";
  $("#plan-errors").hidden = true;
  $("#error-list").replaceChildren();
  $("#plan-lines").replaceChildren();
  hidePreview();
}

// errors are the 422 body's [{file, line, column, message}] (line 0 or absent: no position).
function showPlanErrors(errors, text) {
  const list = $("#error-list");
  const lines = $("#plan-lines");
  list.replaceChildren();
  const byLine = new Map();
  for (const e of errors) {
    const line = Number(e.line) || 0;
    const where = `${e.file ? e.file + ":" : ""}${line || "?"}:${e.column ?? "?"}`;
    const item = el("li", { class: "error-item" },
      line ? el("button", {
        type: "button", class: "link where", text: where, dataset: { line: String(line) },
        onclick: () => gotoLine(line, Number(e.column) || 1),
      }) : el("span", { class: "where", text: where }),
      " ", el("span", { class: "msg", text: e.message }));
    list.append(item);
    if (line) {
      if (!byLine.has(line)) byLine.set(line, []);
      byLine.get(line).push(e);
    }
  }
  lines.replaceChildren();
  const src = (text || "").split(/\r?\n/);
  const width = String(src.length).length;
  src.forEach((content, i) => {
    const n = i + 1;
    const bad = byLine.get(n);
    const row = el("span", { class: bad ? "ln bad" : "ln", id: `plan-line-${n}`, dataset: { line: String(n) } },
      el("span", { class: "no", "aria-hidden": "true", text: String(n).padStart(width, " ") }),
      el("span", { class: "code", text: content || " " }));
    lines.append(row);
    for (const e of bad || []) {
      const col = Math.max(1, Number(e.column) || 1);
      lines.append(el("span", { class: "ln note", role: "note" },
        el("span", { class: "no", "aria-hidden": "true", text: " ".repeat(width) }),
        el("span", { class: "code", text: `${" ".repeat(col - 1)}^ ${n}:${col} ${e.message}` })));
    }
  });
  $("#plan-errors").hidden = false;
}

// Scrolls the marked copy to line, and selects it in the text box from column (1-based) on,
// unless the box shows an uploaded file.
function gotoLine(line, column) {
  const row = document.getElementById(`plan-line-${line}`);
  if (row) row.scrollIntoView({ block: "nearest" });
  const ta = $("#plan-text");
  if (planFile) return;
  const parts = ta.value.split("\n");
  let start = 0;
  for (let i = 0; i < line - 1 && i < parts.length; i++) start += parts[i].length + 1;
  const len = (parts[line - 1] || "").length;
  ta.focus();
  ta.setSelectionRange(start + Math.min(column - 1, len), start + len);
}

function handlePlanError(err, text) {
  const box = $("#plan-result");
  box.className = "result bad";
  const body = err.body;
  if (err.status === 422 && body && Array.isArray(body.errors)) {
    // the service lists at most 50 ("invalid plan: the first 50 of N problems"), so does this
    const detail = body.detail || "invalid plan";
    box.textContent = / of \d+ problems/.test(detail) ? `${detail}, listed below`
      : `${detail}: ${body.errors.length} error(s)`;
    showPlanErrors(body.errors, text);
  } else {
    box.textContent = err.message;
    if (err.status === 401 || err.status === 403) toast(err.message);
  }
}

async function validatePlan() {
  clearPlanResult();
  const p = planBody();
  if (!p.text.trim() && !planFile) {
    $("#plan-result").textContent = "Paste a plan or choose a file first.";
    return;
  }
  try {
    const r = await api("/plans/validate?program=true", { method: "POST", body: p.body, headers: p.headers });
    const box = $("#plan-result");
    box.className = "result ok";
    const travel = typeof r.travel_mm === "number" ? `, travel ${(r.travel_mm / 1000).toFixed(2)} m` : "";
    box.textContent = `Valid: plan ${r.plan}, ${r.bricks} bricks, ${r.steps} steps${travel}.`;
    showPreview(r); // the board and 3D views of the plan, its estimate and reach (preview.js)
  } catch (err) {
    handlePlanError(err, p.text);
  }
}

async function submitPlan(e) {
  e.preventDefault();
  clearPlanResult();
  const p = planBody();
  if (!p.text.trim() && !planFile) {
    $("#plan-result").textContent = "Paste a plan or choose a file first.";
    return;
  }
  const button = $("#submit");
  button.disabled = true;
  try {
    const job = await api(`/jobs${cellQuery()}`, { method: "POST", body: p.body, headers: p.headers });
    submitted = { id: job.id, plan: job.plan, at: new Date() };
    showSubmitted(job);
    await refreshLists();
    selectJob(job.id);
  } catch (err) {
    handlePlanError(err, p.text);
  } finally {
    button.disabled = false;
  }
}

export function initPlanForm() {
  $("#plan-form").addEventListener("submit", submitPlan);
  $("#validate").addEventListener("click", validatePlan);
  const fileInput = $("#plan-file");
  const ta = $("#plan-text");
  fileInput.addEventListener("change", async () => {
    const file = fileInput.files && fileInput.files[0];
    if (!file) return;
    const text = await file.text();
    if (!planFile) typedText = ta.value;
    planFile = { file, text };
    ta.value = text;
    ta.readOnly = true;
    ta.setAttribute("aria-description", `showing the uploaded file ${file.name}`);
    $("#clear-file").hidden = false;
    $("#plan-result").textContent = `File ${file.name} (${file.size} bytes) will be uploaded.`;
  });
  $("#clear-file").addEventListener("click", () => {
    planFile = null;
    fileInput.value = "";
    ta.readOnly = false;
    ta.removeAttribute("aria-description");
    ta.value = typedText;
    $("#clear-file").hidden = true;
    clearPlanResult();
  });
}
