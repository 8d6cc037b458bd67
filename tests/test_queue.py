"""snowpipe.publish.queue (issue 13): frame i publishes while frame i + 1 simulates.

The queue with plain jobs (order, one job in flight, errors handed to the main thread, giving
up at a step), then whole ``snowpipe sim`` runs on the demo shot at a coarse grid (as in
tests/test_simulate_resume.py): the queue on and off write the same bytes, and an error on the
publish thread ends the run with the exit code and message it has on the main thread.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from snowpipe.exceptions import FrameAbandoned, OutputError
from snowpipe.publish.queue import PublishQueue

from test_simulate_resume import DEMO, SETTINGS, assert_same_outputs, sim


def test01_jobs_run_in_order_one_at_a_time_beside_the_caller() -> None:
    done: list[int] = []
    in_flight, peak = [0], [0]
    lock = threading.Lock()
    overlapped = []

    def job(i: int, submitted: threading.Event) -> None:
        with lock:
            in_flight[0] += 1
            peak[0] = max(peak[0], in_flight[0])
        # The caller sets `submitted` once submit() returned: seen only if the job runs beside it.
        overlapped.append(submitted.wait(timeout=5.0))
        done.append(i)
        with lock:
            in_flight[0] -= 1

    with PublishQueue() as queue:
        for i in range(5):
            submitted = threading.Event()
            queue.submit(lambda i=i, s=submitted: job(i, s))
            submitted.set()
    assert done == list(range(5))
    assert peak[0] == 1
    assert all(overlapped)


def test02_a_job_error_is_raised_on_the_main_thread_as_the_same_object() -> None:
    error = OutputError("out/frames/snow.0001.usdc: cannot write: No space left on device")
    ran = []

    def fail() -> None:
        raise error

    queue = PublishQueue()
    queue.submit(fail)
    with pytest.raises(OutputError) as raised:
        queue.submit(lambda: ran.append(2))  # waits for the failed job first
    assert raised.value is error
    assert ran == []
    queue.wait()  # the error was handed over once


def test03_leaving_by_an_exception_abandons_the_job_at_its_next_step() -> None:
    steps: list[int] = []
    finished = []
    started = threading.Event()

    def job(queue: PublishQueue) -> None:
        for k in range(200):
            queue.step()
            steps.append(k)
            started.set()
            time.sleep(0.005)
        finished.append(True)  # where a checkpoint would be written

    with pytest.raises(FrameAbandoned):
        with PublishQueue() as queue:
            queue.submit(lambda: job(queue))
            started.wait(timeout=5.0)
            raise FrameAbandoned("SIGINT again: abandoned the current frame")
    count = len(steps)
    time.sleep(0.05)
    assert 0 < count < 200 and len(steps) == count, "the job stopped, and stayed stopped"
    assert finished == []


def test04_queue_on_and_off_write_the_same_bytes(tmp_path: Path) -> None:
    """The serial loop (overlap=False) is the reference: overlapping the publish with the next
    frame changes when files are written, never what they hold."""
    from snowpipe import _native
    from snowpipe.config import load_shot
    from snowpipe.simulate import run_simulation

    on = tmp_path / "on" / "out"
    run = sim(on)
    assert run.returncode == 0, run.stderr
    off = tmp_path / "off" / "out"
    overrides = [SETTINGS[1], SETTINGS[3]]  # grid.resolution=24, shot.frames=[1,3]
    try:
        run_simulation(load_shot(DEMO, overrides), out_dir=off, threads=2, overlap=False)
    finally:
        _native.set_thread_count(0)
    assert_same_outputs(off, on)


def test05_a_publish_error_ends_the_run_as_it_does_on_the_main_thread(tmp_path: Path) -> None:
    """A frame layer that cannot be written (OUT/frames is a file) is bad output: exit 2 and one
    line naming the file, with the queue on (the CLI) as with it off, and no checkpoint. (OUT is
    an earlier run's, by its stats.json, and --restart replaces it: a folder that is not
    snowpipe's is refused before anything runs.)"""
    from snowpipe import _native
    from snowpipe.config import load_shot
    from snowpipe.simulate import run_simulation

    on = tmp_path / "on" / "out"
    on.mkdir(parents=True)
    (on / "frames").write_text("not a folder")
    (on / "stats.json").write_text('{"snowpipe_version": "0"}')
    run = sim(on, "--restart")
    assert run.returncode == 2, run.stderr
    line = run.stderr.strip().splitlines()[-1]
    off = tmp_path / "off" / "out"
    off.mkdir(parents=True)
    (off / "frames").write_text("not a folder")
    (off / "stats.json").write_text('{"snowpipe_version": "0"}')
    with pytest.raises(OutputError) as raised:
        try:
            run_simulation(load_shot(DEMO, [SETTINGS[1], SETTINGS[3]]), out_dir=off, threads=2, overlap=False,
                           restart=True)
        finally:
            _native.set_thread_count(0)
    assert line == f"snowpipe: error: {raised.value}".replace(str(off), str(on))
    assert "snow.0001.usdc: cannot write" in line
    for out in (on, off):
        assert not (out / "checkpoint" / "manifest.json").exists()
        assert not (out / "vdb" / "snow.0002.vdb").exists(), "the run stopped at the failed frame"
