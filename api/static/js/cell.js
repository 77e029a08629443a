// The header's cell status (GET /cell): its name, simulated or not, each device connected or
// not, the pre-job checks (ready, or the first failing one with what the operator must do),
// idle or running. Other panels follow the same reading through onCell.

import { api } from "./api.js";
import { $, el } from "./dom.js";
import { shortId } from "./format.js";

const listeners = [];

// fn(cell) after each successful reading of GET /cell, right after the header is drawn.
export function onCell(fn) {
  listeners.push(fn);
}

export function setCellOffline(message) {
  $("#cell").replaceChildren(el("span", { class: "dot off" }), el("span", { text: message }));
}

// The pre-job checks (docs/faults.md, "Before a job"): "ready", or "not ready" with the
// failing checks' actions (every one in the title, the first in the text).
function checksTag(checks) {
  if (!Array.isArray(checks) || checks.length === 0) return null;
  const failing = checks.filter((c) => !c.ok);
  if (failing.length === 0) {
    return el("span", { class: "tag", "data-testid": "cell-checks", title: `${checks.length} checks passed`, text: "ready" });
  }
  const lines = failing.map((c) => `${c.name}: ${c.detail}${c.action ? ` - ${c.action}` : ""}`);
  return el("span", {
    class: "tag bad", "data-testid": "cell-checks", title: lines.join("\n"),
    text: `not ready: ${lines[0]}${failing.length > 1 ? ` (+${failing.length - 1} more)` : ""}`,
  });
}

export async function refreshCell() {
  try {
    const cell = await api("/cell");
    const devices = Object.entries(cell.devices || {}).filter(([, dev]) => dev).map(([name, dev]) => // a cell without a support arm has none (null)
      el("span", { class: "dev", title: dev.type || "" },
        el("span", { class: `dot ${dev.connected ? "on" : "off"}`, "aria-hidden": "true" }),
        `${name} ${dev.connected ? "" : "(disconnected)"}`));
    $("#cell").replaceChildren(...[
      el("strong", { text: cell.name || "cell" }),
      cell.simulated ? el("span", { class: "tag", text: "simulated" }) : null,
      ...devices,
      checksTag(cell.checks),
      cell.running_job ? el("span", { class: "tag run", text: `running ${shortId(cell.running_job)}` })
        : el("span", { class: "tag", text: "idle" }),
      cell.last_fault ? el("span", { class: "tag bad", title: String(cell.last_fault), text: "fault" }) : null,
    ].filter(Boolean));
    for (const fn of listeners) fn(cell);
  } catch (err) {
    // 404: a fleet's API, with no cell of its own (its cells are listed beside)
    setCellOffline(err.status === 404 ? "no cell of its own: the cells run on their workers" : err.message);
  }
}
