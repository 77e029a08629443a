// The eif-exec dashboard's entry point (plain ES modules, no framework, nothing fetched but the
// service's API): wires the panels up and starts the polling.
//
// Data flow: the lists (queue, recent jobs), the selected job and the cell are polled; the
// selected job's build (board view, event log, defect table) follows its Server-Sent Events
// stream (selection.js), which replays a job's events from the start, so the board is rebuilt
// from it.

import { initKey } from "./api.js";
import { board, initDefectClicks } from "./board.js";
import { initCamera, initJog } from "./camera.js";
import { refreshCell } from "./cell.js";
import { refreshCells } from "./cells.js";
import { $ } from "./dom.js";
import { initEventLog } from "./events.js";
import { initJobControls, refreshJob } from "./job.js";
import { initQueue, refreshLists } from "./queue.js";
import { selectJob } from "./selection.js";
import { state, TERMINAL } from "./state.js";
import { initPlanForm } from "./submit.js";
import { View3D } from "./view3d.js";

const POLL_LISTS_MS = 2000;
const POLL_JOB_MS = 1000;

function init() {
  initKey();
  initPlanForm();
  initCamera();
  initJog();
  initJobControls();
  initQueue(selectJob);
  initEventLog();
  initDefectClicks();
  new View3D($("#view3d"), board()).start();
  refreshLists();
  refreshCell();
  refreshCells();
  setInterval(refreshLists, POLL_LISTS_MS);
  setInterval(refreshCell, POLL_LISTS_MS);
  setInterval(refreshCells, POLL_LISTS_MS);
  setInterval(() => {
    if (state.selected && state.job && !TERMINAL.has(state.job.state)) refreshJob();
  }, POLL_JOB_MS);
}

init();
