// The selected job's Server-Sent Events stream: one EventSource at a time. The browser resumes
// a dropped stream with Last-Event-ID; events already seen (by sequence number) are dropped
// here, and the stream is closed for good once the job has finished.

const EVENT_KINDS = [
  "job_state", "step_started", "step_finished", "servo", "defect", "calibration", "device_error",
  "log",
];

let stream = null;
let lastSeq = 0;

export function isStreaming() {
  return stream !== null;
}

export function closeStream() {
  if (stream) {
    stream.close();
    stream = null;
  }
}

// Follows url, closing any stream before it. isCurrent() false drops an event unseen;
// onEvent(kind, data, seq) gets each new one (data parsed from JSON, or {message} if it is not
// JSON; seq 0 when the event has no id). On an error the stream is closed if isFinished():
// the server ends a finished job's stream after its last event, and EventSource would
// otherwise reconnect and replay it.
export function openStream(url, { isCurrent, isFinished, onEvent }) {
  closeStream();
  lastSeq = 0;
  const es = new EventSource(url);
  stream = es;
  for (const kind of EVENT_KINDS) {
    es.addEventListener(kind, (ev) => {
      if (!isCurrent()) return;
      const seq = Number(ev.lastEventId) || 0;
      if (seq && seq <= lastSeq) return; // already seen (a resumed stream)
      if (seq) lastSeq = seq;
      let d;
      try {
        d = JSON.parse(ev.data);
      } catch {
        d = { message: ev.data };
      }
      onEvent(kind, d, seq);
    });
  }
  es.onerror = () => {
    if (stream !== es) return;
    if (isFinished()) closeStream();
  };
}
