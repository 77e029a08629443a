"""Durability: a recording cut short anywhere, one still being written, one whose writer
was SIGKILLed, all read back as a prefix of the whole, without raising."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from eif_exec.events import FrameEvent, LogLine, StepFinished
from eif_exec.recorder import (
    TOPIC_SCHEMAS,
    McapRecorder,
    complete_prefix,
    read_any,
    read_partial,
    read_recording,
)
from eif_exec.recorder.read import MAGIC_SIZE
from tests.eif_exec.recorder.test_recorder import JOB, T0, jpeg, record_job, synthetic_job, tower

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("dur") / "job.mcap"
    # small chunks, so that the file has many of them to cut between
    record_job(path, tower(), chunk_size=16_000)
    return path.read_bytes()


def test_a_truncated_copy_reads_back_a_prefix_at_every_cut(whole: bytes) -> None:
    full = read_recording(whole)
    n = len(whole)
    cuts = sorted({0, 3, MAGIC_SIZE, MAGIC_SIZE + 5, 100, n // 7, n // 3, n // 2, n - 40, n - 1})
    cuts += list(range(200, n, max(1, n // 37)))
    counts = []
    for cut in sorted(set(cuts)):
        part = read_partial(whole[:cut])
        assert not part.complete
        assert part.stopped is not None
        assert part.messages == full.messages[: len(part.messages)], cut
        counts.append(len(part.messages))
    assert counts == sorted(counts)  # more bytes never give fewer messages
    assert counts[0] == 0
    assert counts[-1] > 0.9 * len(full.messages)
    # a cut anywhere in the summary keeps every message and the metadata
    summary_cut = read_partial(whole[: n - 40])
    assert summary_cut.messages == full.messages
    assert summary_cut.metadata == full.metadata


def test_the_normal_reader_refuses_a_truncated_file_and_read_any_falls_back(
    whole: bytes,
) -> None:
    cut = whole[: len(whole) // 2]
    with pytest.raises(Exception):  # noqa: B017, PT011 - mcap raises several types here
        read_recording(cut)
    assert read_any(cut).messages == read_partial(cut).messages
    assert read_any(whole).complete


def test_complete_prefix_ends_on_a_record_boundary(whole: bytes, tmp_path: Path) -> None:
    assert complete_prefix(whole) == len(whole)
    assert complete_prefix(whole[:5]) == 0
    for cut in (len(whole) // 4, len(whole) // 2, len(whole) - 3):
        end = complete_prefix(whole[:cut])
        assert MAGIC_SIZE <= end <= cut
        # what the API serves: the whole-record prefix reads to its end, without a tear
        part = read_partial(whole[:end])
        assert (part.stopped or "").startswith("truncated: no ")
        assert part.messages == read_partial(whole[:cut]).messages
    path = tmp_path / "cut.mcap"
    path.write_bytes(whole[:1000])
    assert complete_prefix(path) == complete_prefix(whole[:1000])


def test_a_corrupt_chunk_ends_the_read_without_raising(whole: bytes) -> None:
    full = read_recording(whole)
    broken = bytearray(whole)
    middle = len(whole) // 2
    broken[middle : middle + 64] = bytes(64)
    part = read_partial(bytes(broken))
    assert not part.complete
    assert part.stopped is not None
    assert 0 < len(part.messages) < len(full.messages)
    assert part.messages == full.messages[: len(part.messages)]


def test_a_file_being_written_reads_up_to_the_last_step(tmp_path: Path) -> None:
    program = tower()
    path = tmp_path / "live.mcap"
    rec = McapRecorder(path, program, {"cell": "sim"}, job_id=JOB)
    try:
        # before any event: header, schemas, channels, metadata and the first scene
        part = read_partial(path)
        assert part.metadata["job"]["cell"] == "sim"
        assert {m.topic for m in part.messages} == {"/eif/scene", "/eif/tf"}
        assert part.channels == {t: ("json", s) for t, s in TOPIC_SCHEMAS.items()}
        seen = 0
        for event in synthetic_job(program):
            rec(event)
            if isinstance(event, StepFinished):  # a step's end is flushed at once
                events = read_partial(path).events()
                assert events[-1] == event
                assert len(events) > seen
                seen = len(events)
        # a frame alone stays in the chunk in progress (chunk_size, max age not reached)
        rec(
            FrameEvent(job_id=JOB, step_id=None, t_ns=T0 + 10**9, jpeg=jpeg(1), width=64, height=48)
        )
        assert read_partial(path).topic("/eif/camera")[-1].log_time_ns < T0 + 10**9
        rec.flush()
        assert read_partial(path).topic("/eif/camera")[-1].log_time_ns == T0 + 10**9
    finally:
        rec.close()
    assert read_recording(path).complete


def test_chunks_end_by_size_and_by_age(tmp_path: Path) -> None:
    path = tmp_path / "age.mcap"
    with McapRecorder(path, tower(), {}, chunk_size=10**9, max_chunk_age_s=0.5) as rec:
        for i in range(5):  # 0.3 s apart in event time: the third message ends the chunk
            rec(LogLine(job_id=JOB, t_ns=T0 + i * 300_000_000, message=str(i)))
            if i == 1:
                assert [m.json()["message"] for m in read_partial(path).topic("/eif/log")] == []
            if i == 2:
                logs = [m.json()["message"] for m in read_partial(path).topic("/eif/log")]
                assert logs == ["0", "1", "2"]
    path = tmp_path / "size.mcap"
    with McapRecorder(path, tower(), {}, chunk_size=1) as rec:
        rec(FrameEvent(job_id=JOB, step_id=None, t_ns=T0, jpeg=jpeg(1), width=64, height=48))
        assert len(read_partial(path).topic("/eif/camera")) == 1


CHILD = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from eif_exec.events import EventBus, FrameEvent, StepFinished
    from eif_exec.recorder import McapRecorder
    from tests.eif_exec.recorder.test_recorder import synthetic_job, tower

    program = tower()
    bus = EventBus()
    rec = McapRecorder(sys.argv[1], program, {"cell": "child"})
    bus.subscribe(rec)
    finished = 0
    for event in synthetic_job(program):
        event = bus.publish(event)
        if isinstance(event, StepFinished):
            finished += 1
            if finished == 7:
                print("seq", event.seq, flush=True)
                break
    # one more frame, in the chunk in progress when the kill comes
    t_ns = event.t_ns + 1
    bus.publish(FrameEvent(job_id="job-1", step_id=None, t_ns=t_ns, jpeg=b"x", width=1, height=1))
    print("frame", t_ns, flush=True)
    time.sleep(60)
    """
)


def test_a_sigkilled_recording_is_readable_up_to_the_kill(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        assert line.startswith("seq "), (line, child.stderr.read() if child.stderr else "")
        last_seq = int(line.split()[1])
        kind, lost_t_ns = child.stdout.readline().split()
        assert kind == "frame"
    finally:
        child.send_signal(signal.SIGKILL)
        child.communicate(timeout=10)
    assert child.returncode == -signal.SIGKILL
    part = read_partial(path)
    assert not part.complete
    events = part.events()
    assert [e.seq for e in events] == list(range(1, last_seq + 1))
    assert isinstance(events[-1], StepFinished)
    assert part.metadata["job"]["cell"] == "child"
    frames = part.topic("/eif/camera")
    assert frames
    assert frames[-1].log_time_ns < int(lost_t_ns)
    with pytest.raises(Exception):  # noqa: B017, PT011 - no summary, no footer
        read_recording(path)
