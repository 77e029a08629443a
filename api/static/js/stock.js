// The stock sheet (which brick goes in which stock slot, GET /jobs/{id}/stock-sheet) and the
// operator's prompts about it: the confirmation a cell asks for before a job starts
// (executor.confirm_stock), and the refill a job paused for ("refill stock slot SLOT"),
// with the slot marked on the sheet and a button that resumes. stock.html prints the sheet.

import { api, API, postJson } from "./api.js";
import { $, el, svg, toast } from "./dom.js";
import { shortId } from "./format.js";
import { state } from "./state.js";

export const STOCK_WAIT = "waiting for the operator to confirm the stock sheet";
const REFILL = /^refill stock slot (\S+?):/;

let sheet = null; // the selected job's sheet
let prompt = null; // {kind: "confirm"} or {kind: "refill", slot}

// The slot a job's pause reason asks to refill (null: none).
export function refillSlot(reason) {
  const m = REFILL.exec(reason || "");
  return m ? m[1] : null;
}

// A colour of the plan (a name, #rrggbb, an LDraw code, RGB) as CSS, or null.
function cssColour(c) {
  if (Array.isArray(c)) {
    const k = c.slice(0, 3).every((v) => v <= 1) ? 255 : 1;
    return `rgb(${c.slice(0, 3).map((v) => Math.round(v * k)).join(" ")})`;
  }
  if (typeof c === "string" && CSS.supports("color", c)) return c;
  return null;
}

function colourName(c) {
  if (c === null || c === undefined) return "any colour";
  if (Array.isArray(c)) return `rgb ${c.join(", ")}`;
  if (typeof c === "number") return `LDraw colour ${c}`;
  return String(c);
}

function swatch(fill) {
  const sw = el("span", { class: "sw" });
  sw.style.background = fill; // CSSOM: the CSP refuses style attributes
  return sw;
}

function slotLabel(s) {
  return `${s.type} ${colourName(s.color)}`;
}

// The sheet as a table and a drawing of the storage plate (mark: the slot to refill).
export function sheetView(s, mark = null) {
  const [W, H] = s.stock_studs;
  const U = 10;
  const plate = svg("svg", {
    viewBox: `-12 -4 ${W * U + 16} ${H * U + 16}`, class: "stock-svg", role: "img",
    "aria-label": `the storage plate, ${W} x ${H} studs, with ${s.slots.length} slots`,
  });
  plate.append(svg("rect", { x: 0, y: 0, width: W * U, height: H * U, class: "plate" }));
  for (let i = 0; i <= W; i += 8) plate.append(svg("text", { x: i * U, y: H * U + 9, class: "axis", "text-anchor": "middle" }, i));
  for (let j = 0; j <= H; j += 8) plate.append(svg("text", { x: -2, y: (H - j) * U + 3, class: "axis", "text-anchor": "end" }, j));
  for (const slot of s.slots) {
    const m = /(\d+)\s*x\s*(\d+)/i.exec(slot.type) || [0, 1, 1];
    let w = Number(m[1]), h = Number(m[2]);
    if (slot.rot % 180 === 90) [w, h] = [h, w];
    const [x, y] = slot.at;
    const fill = cssColour(slot.color);
    const g = svg("g", { class: `slot${slot.slot === mark ? " to-refill" : ""}${slot.station ? " station" : ""}`, "data-slot": slot.slot });
    g.append(svg("title", {}, `${slot.slot}: ${slotLabel(slot)} for ${slot.bricks.join(", ")}`));
    const rect = svg("rect", { x: x * U + 0.8, y: (H - y - h) * U + 0.8, width: w * U - 1.6, height: h * U - 1.6, rx: 1.5 });
    if (fill) rect.style.fill = fill; // CSSOM: the CSP refuses style attributes
    g.append(rect);
    g.append(svg("text", { x: (x + w / 2) * U, y: (H - y - h / 2) * U + 2.5, "text-anchor": "middle", class: "slot-id" }, slot.slot));
    plate.append(g);
  }
  const rows = s.slots.map((slot, i) => {
    const fill = cssColour(slot.color);
    return el("tr", { class: slot.slot === mark ? "to-refill" : null, dataset: { slot: slot.slot } },
      el("td", { class: "num", text: String(i + 1) }),
      el("th", { scope: "row", class: "mono", text: slot.slot + (slot.station ? " (station)" : "") }),
      el("td", { class: "mono", text: `${slot.at[0]}, ${slot.at[1]}, layer ${slot.at[2]}${slot.rot ? `, rot ${slot.rot}` : ""}` }),
      el("td", { text: slot.type }),
      el("td", {}, fill ? swatch(fill) : null, " ", colourName(slot.color)),
      el("td", { class: "mono small", text: slot.bricks.join(", ") }),
      el("td", { class: "check", "aria-label": "loaded" }, "☐"));
  });
  const verb = s.mode === "disassemble" ? "Leave empty (the job fills them)" : "Load";
  return el("div", { class: "sheet" },
    el("p", { class: "small" }, `${verb}: ${s.slots.length} slots, ${s.bricks} bricks of plan `, el("b", { text: s.plan }),
      ". Studs x, y on the storage plate from its origin corner."),
    el("div", { class: "sheet-body" },
      el("div", { class: "table-wrap" }, el("table", { class: "stock-table", "data-testid": "stock-table" },
        el("thead", {}, el("tr", {},
          ...["#", "Slot", "At (x, y, layer)", "Type", "Colour", "Bricks", "✓"].map((t) => el("th", { scope: "col", text: t })))),
        el("tbody", {}, ...rows))),
      plate));
}

// -- the selected job's sheet and prompts -----------------------------------------------------

export function clearStock() {
  sheet = null;
  prompt = null;
  $("#stock-sheet").replaceChildren(el("p", { class: "muted", text: "Select a job to see what to load." }));
  $("#refill").hidden = true;
}

export async function loadStockSheet(id) {
  try {
    const s = await api(`/jobs/${id}/stock-sheet`);
    if (state.selected !== id) return;
    sheet = s;
  } catch (err) {
    if (state.selected !== id) return;
    $("#stock-sheet").replaceChildren(el("p", { class: "muted", text: `No stock sheet: ${err.message}` }));
    return;
  }
  renderStock();
}

function renderStock() {
  const host = $("#stock-sheet");
  if (!sheet) return;
  const mark = prompt && prompt.kind === "refill" ? prompt.slot : null;
  const link = el("a", { href: `stock.html?job=${encodeURIComponent(sheet.job_id)}`, target: "_blank", rel: "noopener", class: "print-link", text: "Printable sheet" });
  host.replaceChildren(el("div", { class: "row sheet-head" }, link), sheetView(sheet, mark));
  host.dataset.slots = String(sheet.slots.length);
  host.dataset.refill = mark || "";
}

// The selected job's state or reason changed (a job_state event, or the job loaded).
export function stockJobState(job) {
  if (!job) return;
  const slot = job.state === "paused" ? refillSlot(job.reason) : null;
  const waiting = job.state === "paused" && (job.reason || "").startsWith(STOCK_WAIT);
  prompt = slot ? { kind: "refill", slot } : waiting ? { kind: "confirm" } : null;
  renderPrompt(job);
  renderStock();
  if (prompt) $("#stock-details").open = true; // the sheet says what to load or refill
}

function renderPrompt(job) {
  const box = $("#refill");
  if (!prompt) {
    box.hidden = true;
    box.replaceChildren();
    return;
  }
  box.hidden = false;
  box.dataset.kind = prompt.kind;
  const id = job.id;
  if (prompt.kind === "confirm") {
    box.replaceChildren(
      el("p", {}, el("b", { text: "Load the stock: " }), "the cell waits for the stock sheet below to be confirmed before the job starts."),
      el("button", { type: "button", class: "primary", "data-testid": "confirm-stock", text: "Confirm stock loaded", onclick: (e) => act(e.target, `/jobs/${id}/stock-sheet/confirm`) }));
    return;
  }
  const line = sheet && sheet.slots.find((s) => s.slot === prompt.slot);
  const what = line ? `a ${slotLabel(line)} (for ${line.bricks.join(", ")})` : "its brick";
  box.replaceChildren(
    el("p", {}, el("b", { text: `Refill stock slot ${prompt.slot}: ` }),
      `it is empty. Put ${what} in it`, line ? ` at studs ${line.at[0]}, ${line.at[1]} of the storage plate` : "",
      ", then resume: the job picks there again."),
    el("button", { type: "button", class: "primary", "data-testid": "refilled", text: `Refilled ${prompt.slot}: resume`, onclick: (e) => act(e.target, `/jobs/${id}/resume`) }));
}

async function act(button, path) {
  button.disabled = true;
  try {
    await postJson(path, {});
  } catch (err) {
    toast(err.message);
    button.disabled = false;
  }
}

// -- stock.html: the printable sheet ----------------------------------------------------------

export async function initStockPage() {
  const id = new URLSearchParams(location.search).get("job");
  const host = $("#sheet");
  if (!id) {
    host.replaceChildren(el("p", { text: "No job: open this page as stock.html?job=ID (the dashboard's Printable sheet link)." }));
    return;
  }
  $("#print").addEventListener("click", () => window.print());
  try {
    const s = await api(`/jobs/${encodeURIComponent(id)}/stock-sheet`);
    document.title = `Stock sheet: ${s.plan} (job ${shortId(id)})`;
    $("#sheet-title").textContent = `Stock sheet: ${s.plan}`;
    $("#sheet-job").textContent = `job ${id} · ${new Date().toLocaleString()} · ${API}/jobs/${id}/stock-sheet`;
    host.replaceChildren(sheetView(s));
    host.dataset.slots = String(s.slots.length);
  } catch (err) {
    host.replaceChildren(el("p", { class: "bad", text: `Could not load the sheet of job ${id}: ${err.message}` }));
  }
}
