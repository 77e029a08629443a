// Text for durations, times, numbers, measured values, poses and job ids ("–" when unknown).

export function fmtDuration(s) {
  if (s === null || s === undefined || Number.isNaN(s)) return "–";
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  return h ? `${h} h ${m} min` : m ? `${m} min ${sec} s` : `${sec} s`;
}

// An ISO timestamp as the browser's local time of day.
export function fmtTime(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? String(iso) : d.toLocaleTimeString();
}

export function fmtNum(v, digits = 2) {
  return typeof v === "number" ? v.toFixed(digits) : String(v);
}

// "3 / 12": a job's bricks done of its bricks, as its panel and its row in the job lists show
// it (for the selected job both from the panel's reading: job.js).
export function bricksText(job) {
  const p = (job && job.progress) || {};
  return `${p.bricks_done ?? 0} / ${p.bricks_total ?? "?"}`;
}

// A pose with x_mm, y_mm, z_mm, yaw_deg (the TCP) as "x 1.00  y 2.00  z 3.00  yaw 4.00".
export function fmtPose(p) {
  if (!p || typeof p !== "object") return p ? String(p) : "–";
  const parts = [];
  for (const [k, label] of [["x_mm", "x"], ["y_mm", "y"], ["z_mm", "z"], ["yaw_deg", "yaw"]]) {
    if (typeof p[k] === "number") parts.push(`${label} ${p[k].toFixed(2)}`);
  }
  return parts.length ? parts.join("  ") : JSON.stringify(p);
}

// A job id cut to its first 8 characters when it is longer than 10.
export function shortId(id) {
  return String(id).length > 10 ? String(id).slice(0, 8) : String(id);
}
