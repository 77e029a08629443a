// Selecting a job, and following it: its program and state are loaded, then its event stream
// is fanned out to the job panel, the board, the defect table and the event log.

import { api, API } from "./api.js";
import {
  applyCalibration, applyStepFinished, loadProgram, markDefective, renderBoard, renderBoardSoon, resetBoard,
  setCurrentBrick,
} from "./board.js";
import { clearDefects, defectsOnStepFinished, refreshDefects, refreshDefectsSoon } from "./defects.js";
import { $, toast } from "./dom.js";
import { addLog, clearLog } from "./events.js";
import { shortId } from "./format.js";
import { renderJob, refreshJobSoon } from "./job.js";
import { markSelected, refreshLists } from "./queue.js";
import { closeStream, isStreaming, openStream } from "./sse.js";
import { clearStock, loadStockSheet, stockJobState } from "./stock.js";
import { selectedJobFinished, state, TERMINAL } from "./state.js";

// Shows job id in every panel; selecting the job already followed does nothing.
export async function selectJob(id) {
  if (state.selected === id && isStreaming()) return;
  closeStream();
  state.selected = id;
  state.job = null;
  resetBoard();
  clearLog();
  clearDefects();
  clearStock();
  $("#job-title").textContent = shortId(id);
  markSelected(id);
  try {
    const [job, program] = await Promise.all([api(`/jobs/${id}`), api(`/jobs/${id}/program`)]);
    if (state.selected !== id) return;
    state.job = job;
    loadProgram(program);
    renderJob();
    renderBoard();
    openStream(`${API}/jobs/${encodeURIComponent(id)}/events`, {
      isCurrent: () => state.selected === id,
      isFinished: selectedJobFinished,
      onEvent,
    });
    refreshDefects();
    loadStockSheet(id).then(() => stockJobState(state.job));
  } catch (err) {
    toast(`Could not load job ${shortId(id)}: ${err.message}`);
  }
}

// One new event of the selected job's stream (see sse.js).
function onEvent(kind, d, seq) {
  switch (kind) {
    case "step_started":
      setCurrentBrick(d.brick);
      renderBoardSoon();
      break;
    case "step_finished":
      applyStepFinished(d);
      defectsOnStepFinished();
      renderBoardSoon();
      refreshJobSoon();
      break;
    case "calibration":
      applyCalibration(d);
      renderBoardSoon();
      break;
    case "defect":
      markDefective(d.brick, d.defect_kind);
      renderBoardSoon();
      refreshDefectsSoon();
      refreshJobSoon();
      break;
    case "job_state":
      if (state.job) state.job = { ...state.job, state: d.state, reason: d.reason ?? state.job.reason };
      stockJobState(state.job);
      if (TERMINAL.has(d.state)) {
        setCurrentBrick(null);
        renderBoardSoon();
        closeStream(); // the job's last event: EventSource must not reconnect
        refreshDefectsSoon();
      }
      renderJob();
      refreshJobSoon();
      refreshLists();
      break;
    default:
      break;
  }
  addLog(seq, kind, d);
}
