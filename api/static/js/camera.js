// The EiF camera and teleoperation panel: the live view (a JPEG polled about 4 times a second,
// with the measured offset from its headers, or the MJPEG stream), the TCP readout and the jog
// buttons, which are disabled while a job holds the cell.

import { API, api, postJson } from "./api.js";
import { onCell, refreshCell } from "./cell.js";
import { $ } from "./dom.js";
import { fmtPose, shortId } from "./format.js";
import { state } from "./state.js";

const CAMERA_GAP_MS = 250;

let camUrl = null; // the object URL of the frame shown, revoked when the next one replaces it
let camTimer = null;
let camBusy = false;

function showCamMessage(text) {
  const m = $("#cam-msg");
  m.textContent = text || "";
  m.hidden = !text;
}

// The offset the perception measured in this frame: X-Offset-Mm "x,y" (mm), X-Yaw-Deg, the
// numbers the overlay writes on the frame (dx, dy, yaw: image axes, from its cyan tool-centre
// crosshair); shown once the frame they belong to is.
function readOffset(res) {
  const off = res.headers.get("X-Offset-Mm");
  const yaw = res.headers.get("X-Yaw-Deg");
  const [x, y] = off ? off.split(",").map(Number) : [NaN, NaN];
  $("#off-x").textContent = Number.isFinite(x) ? `${x.toFixed(3)} mm` : "–";
  $("#off-y").textContent = Number.isFinite(y) ? `${y.toFixed(3)} mm` : "–";
  const yv = yaw === null ? NaN : Number(yaw);
  $("#off-yaw").textContent = Number.isFinite(yv) ? `${yv.toFixed(2)}°` : "–";
}

async function grabFrame() {
  if (camBusy) return;
  camBusy = true;
  try {
    const res = await fetch(`${API}/cell/camera.jpg`, { cache: "no-store" });
    if (!res.ok) throw new Error(`camera: ${res.status}`);
    const blob = await res.blob();
    const url = URL.createObjectURL(blob);
    // decoded off the page first, then shown and its numbers written in one task: the
    // readout never runs ahead of (or lags) the frame it was measured in
    const next = new Image();
    next.src = url;
    try {
      await next.decode();
    } catch {
      // a frame that does not decode: its numbers still say what was measured
    }
    $("#cam-img").src = url;
    readOffset(res);
    if (camUrl) URL.revokeObjectURL(camUrl);
    camUrl = url;
    showCamMessage("");
  } catch (err) {
    showCamMessage(`No camera frame (${err.message}).`);
  } finally {
    camBusy = false;
  }
}

function scheduleCamera(delay = CAMERA_GAP_MS) {
  clearTimeout(camTimer);
  camTimer = setTimeout(cameraTick, delay);
}

// One poll: a frame while live, polled and the page visible (every 2 s after a failure);
// otherwise a look again in a second.
async function cameraTick() {
  const live = $("#cam-live").checked;
  const mjpeg = $("#cam-mjpeg").checked;
  if (live && !mjpeg && document.visibilityState === "visible") {
    await grabFrame();
    scheduleCamera($("#cam-msg").hidden ? CAMERA_GAP_MS : 2000);
  } else {
    scheduleCamera(1000);
  }
}

export function initCamera() {
  const img = $("#cam-img");
  const apply = () => {
    const live = $("#cam-live").checked;
    const mjpeg = $("#cam-mjpeg").checked;
    if (live && mjpeg) {
      img.src = `${API}/cell/camera.mjpg`;
      for (const id of ["#off-x", "#off-y", "#off-yaw"]) $(id).textContent = "(stream)";
    } else if (img.src.includes("camera.mjpg")) {
      img.removeAttribute("src"); // closes the stream
    }
    if (live && !mjpeg) scheduleCamera(0);
  };
  $("#cam-live").addEventListener("change", apply);
  $("#cam-mjpeg").addEventListener("change", apply);
  img.addEventListener("error", () => {
    if ($("#cam-mjpeg").checked) showCamMessage("The camera stream is unavailable.");
  });
  scheduleCamera(0);
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "visible") scheduleCamera(0);
  });
}

// The running job's state, for the jog lock: the selected job's reading if it is that job,
// else GET /jobs/{id}.
async function runningJobState(id) {
  if (state.job && state.job.id === id) return state.job.state;
  try {
    return (await api(`/jobs/${encodeURIComponent(id)}`)).state;
  } catch {
    return null;
  }
}

// The TCP and the jog lock from a reading of GET /cell: jogging works while the cell is idle
// and while its job is paused (the service allows it there: the arm waits lifted clear, and
// the next step travels from wherever it is left). The last jog's message stays
// (data-sticky) once the lock is lifted.
async function showCell(cell) {
  $("#tcp").textContent = fmtPose(cell.tcp_pose);
  const id = cell.running_job;
  const paused = id ? (await runningJobState(id)) === "paused" : false;
  const busy = Boolean(id) && !paused;
  $("#jog").disabled = busy;
  $("#jog").dataset.lock = busy ? "running" : paused ? "paused" : "idle";
  $("#jog-msg").textContent = busy
    ? `Jogging is disabled while job ${shortId(id)} moves: pause it to jog.`
    : paused && !$("#jog-msg").dataset.sticky
      ? `Job ${shortId(id)} is paused: jogging moves the arm at its travel height; on resume the next step travels to its target from there.`
      : $("#jog-msg").dataset.sticky || "";
}

function radioValue(name) {
  const r = document.querySelector(`input[name="${name}"]:checked`);
  return r ? Number(r.value) : 0;
}

// dir is a button's data-jog: "x+", "x-", "y+", "y-", "yaw+" or "yaw-", by the chosen step.
async function jog(dir) {
  const mm = radioValue("mm"), deg = radioValue("deg");
  const move = { dx_mm: 0, dy_mm: 0, dyaw_deg: 0 };
  const sign = dir.endsWith("+") ? 1 : -1;
  if (dir.startsWith("yaw")) move.dyaw_deg = sign * deg;
  else if (dir.startsWith("x")) move.dx_mm = sign * mm;
  else move.dy_mm = sign * mm;
  const msg = $("#jog-msg");
  try {
    const r = await postJson("/cell/jog", move);
    msg.className = "small muted";
    msg.dataset.sticky = `Moved ${dir} by ${dir.startsWith("yaw") ? deg + "°" : mm + " mm"}.`;
    msg.textContent = msg.dataset.sticky;
    $("#tcp").textContent = fmtPose(r.tcp_pose);
    grabFrame();
  } catch (err) {
    msg.className = "small bad";
    msg.dataset.sticky = err.message;
    msg.textContent = err.message;
    if (err.status === 409) refreshCell();
  }
}

export function initJog() {
  for (const b of document.querySelectorAll("[data-jog]")) {
    b.addEventListener("click", () => jog(b.dataset.jog));
  }
  onCell(showCell);
}
