// What the panels share: the selected job (its id and its latest JobPublic). Each panel keeps
// the rest of its own state.

export const TERMINAL = new Set(["completed", "failed", "cancelled"]);

export const state = {
  selected: null, // job id
  job: null, // JobPublic of the selected job
};

// The selected job has reached completed, failed or cancelled.
export function selectedJobFinished() {
  return Boolean(state.job && TERMINAL.has(state.job.state));
}
