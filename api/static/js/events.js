// The event log: the selected job's events, newest first, one line each, capped at LOG_CAP;
// servo iterations are kept but shown only while "servo" is ticked.

import { $, el } from "./dom.js";
import { fmtNum } from "./format.js";

const LOG_CAP = 300;

let entries = []; // {seq, kind, cls, text}, oldest first

export function clearLog() {
  entries = [];
  $("#log").replaceChildren();
}

function summarize(kind, d) {
  switch (kind) {
    case "job_state":
      return `${d.previous ? d.previous + " → " : ""}${d.state}${d.reason ? " (" + d.reason + ")" : ""}`;
    case "step_started":
      return `${d.step_id} started`;
    case "step_finished": {
      const parts = [`${d.step_id} ${d.ok ? "ok" : "FAILED"}`];
      if (d.iterations) parts.push(`${d.iterations} servo it.`);
      if (typeof d.duration_s === "number") parts.push(`${d.duration_s.toFixed(2)} s`);
      if (d.error) parts.push(d.error);
      return parts.join(" · ");
    }
    case "servo":
      return `${d.step_id} #${d.iteration}: x ${fmtNum(d.x_mm, 3)} y ${fmtNum(d.y_mm, 3)} mm, yaw ${fmtNum(d.yaw_deg, 2)}°`;
    case "defect":
      return `${d.defect_kind} ${d.brick}: ${d.message || ""}${d.action ? " → " + d.action : ""}`;
    case "calibration":
      return `${d.plate} plate off by x ${fmtNum(d.dx_mm, 3)} y ${fmtNum(d.dy_mm, 3)} mm, yaw ${fmtNum(d.yaw_deg, 3)}° ` +
        `(${d.peeks} peeks${d.verdict === "accepted" ? "" : `; ${d.step_id} ${d.verdict}, ${fmtNum(d.miss_mm, 2)} mm off`})`;
    case "device_error":
      return `${d.device}: ${d.error}${d.message ? " – " + d.message : ""}`;
    case "log":
      return `[${d.level || "info"}] ${d.message}`;
    default:
      return JSON.stringify(d);
  }
}

// One event of the stream (seq 0 when it has none), added at the top.
export function addLog(seq, kind, d) {
  const cls = kind === "defect" || kind === "device_error" || (kind === "step_finished" && !d.ok)
    || (kind === "log" && ["error", "warning"].includes(d.level))
    ? "bad" : kind === "job_state" ? "state" : "";
  const entry = { seq, kind, cls, text: summarize(kind, d) };
  entries.push(entry);
  if (entries.length > LOG_CAP) entries.splice(0, entries.length - LOG_CAP);
  if (kind === "servo" && !$("#show-servo").checked) return;
  const log = $("#log");
  log.prepend(logItem(entry));
  while (log.childElementCount > LOG_CAP) log.lastElementChild.remove();
}

function logItem(e) {
  return el("li", { class: `ev k-${e.kind} ${e.cls}`, dataset: { kind: e.kind } },
    el("span", { class: "seq", text: e.seq ? `#${e.seq}` : "" }),
    el("span", { class: "kind", text: e.kind }),
    el("span", { class: "txt", text: e.text }));
}

function rerenderLog() {
  const showServo = $("#show-servo").checked;
  const log = $("#log");
  log.replaceChildren();
  for (const e of entries) {
    if (e.kind === "servo" && !showServo) continue;
    log.prepend(logItem(e));
  }
}

export function initEventLog() {
  $("#show-servo").addEventListener("change", rerenderLog);
}
