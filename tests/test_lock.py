"""One writer per output folder (issue 14): leases, takeovers, and the verbs that take them.

The in-process tests play several holders from threads (a lease is per thread of a process,
as it is per process across processes). The subprocess tests run real ``snowpipe sim`` and
``render`` on the demo shot at a coarse grid (test_simulate_resume's settings); a sim is
frozen mid-publish with ``SNOWPIPE_TEST_STOP_AT`` (SIGSTOP, see snowpipe.plumbing.signals), so the
overlap is certain, not a race. Outputs are compared byte for byte with an uninterrupted run
(test_simulate_resume.assert_same_outputs).
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from snowpipe.plumbing import lock
from snowpipe.exceptions import OutputError
from snowpipe.plumbing.lock import EXCLUSIVE, SHARED, LockHeld, LockLost, output_lock
from test_simulate_resume import DEMO, REPO, SETTINGS, assert_same_outputs, reference, sim  # noqa: F401

RENDER = ["--res", "16", "--spp", "1", "--turntable", "1"]
OTHER_HOST = "render-node-17"


def held_in_thread(folder: Path, mode: str, verb: str = "render") -> tuple[threading.Event, threading.Thread]:
    """Hold ``folder``'s lease from another thread until the returned event is set."""
    taken, done = threading.Event(), threading.Event()

    def hold() -> None:
        with output_lock(folder, mode, verb):
            taken.set()
            done.wait(30)

    thread = threading.Thread(target=hold, daemon=True)
    thread.start()
    assert taken.wait(10), "the holder thread did not get its lease"
    return done, thread


def forge_lease(folder: Path, name: str, **changes) -> lock.Holder:
    holder = replace(lock.new_holder(EXCLUSIVE if name == "exclusive.json" else SHARED, "sim"), **changes)
    lock.lock_dir(folder).mkdir(parents=True, exist_ok=True)
    lock.write_lease(lock.lock_dir(folder) / name, holder)
    return holder


def exited_pid() -> int:
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def render(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "snowpipe", "render", str(DEMO), "--out", str(out), *SETTINGS,
                           *RENDER, *extra], cwd=REPO, capture_output=True, text=True, timeout=600)


def start_frozen_sim(out: Path, point: str, *extra: str) -> subprocess.Popen[str]:
    """A ``snowpipe sim`` that SIGSTOPs itself at ``point`` (e.g. publish:2) holding its lock."""
    proc = subprocess.Popen([sys.executable, "-m", "snowpipe", "sim", str(DEMO), "--out", str(out), *SETTINGS,
                             *extra], cwd=REPO, env={**os.environ, "SNOWPIPE_TEST_STOP_AT": point},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status = os.waitpid(proc.pid, os.WUNTRACED)
    assert os.WIFSTOPPED(status), f"the sim ended before {point} (status {status})"
    return proc


def resume(proc: subprocess.Popen[str]) -> tuple[int, str]:
    os.kill(proc.pid, signal.SIGCONT)
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err


def snapshot(out: Path) -> dict[str, tuple[bytes, int]]:
    """Every file's bytes and mtime, the lock folder excluded (its holder renews it)."""
    return {p.relative_to(out).as_posix(): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(out.rglob("*"))
            if p.is_file() and lock.LOCK_DIR not in p.relative_to(out).parts}


# ---- the lease itself, in process ----------------------------------------------------------


def test01_a_second_exclusive_holder_fails_naming_the_first(tmp_path: Path) -> None:
    done, thread = held_in_thread(tmp_path, EXCLUSIVE, "sim")
    try:
        with pytest.raises(LockHeld) as caught:
            with output_lock(tmp_path, EXCLUSIVE, "sim"):
                pass
    finally:
        done.set()
        thread.join()
    message = str(caught.value)
    assert "\n" not in message
    assert f"snowpipe sim on host {socket.gethostname()}, pid {os.getpid()}" in message and "started 20" in message
    with output_lock(tmp_path, EXCLUSIVE, "sim"):  # released: free again
        pass
    assert not lock.lock_dir(tmp_path).exists(), "the last holder leaves no lock folder"


def test02_shared_leases_coexist_and_exclude_an_exclusive_one(tmp_path: Path) -> None:
    holders = [held_in_thread(tmp_path, SHARED) for _ in range(2)]
    try:
        assert [h.mode for h in lock.holders(tmp_path)] == [SHARED, SHARED]
        with pytest.raises(LockHeld, match="snowpipe render"):
            with output_lock(tmp_path, EXCLUSIVE, "sim"):
                pass
        assert [h.mode for h in lock.holders(tmp_path)] == [SHARED, SHARED], "the refused one withdrew"
    finally:
        for done, thread in holders:
            done.set()
            thread.join()
    assert lock.holders(tmp_path) == []


def test03_an_exclusive_lease_excludes_shared_ones(tmp_path: Path) -> None:
    done, thread = held_in_thread(tmp_path, EXCLUSIVE, "sim")
    try:
        with pytest.raises(LockHeld, match="snowpipe sim"):
            with output_lock(tmp_path, SHARED, "render"):
                pass
        assert [h.mode for h in lock.holders(tmp_path)] == [EXCLUSIVE], "the refused one withdrew its lease"
    finally:
        done.set()
        thread.join()


def test04_a_dead_holder_on_this_host_is_taken_over_with_a_warning(tmp_path: Path,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    dead = exited_pid()
    forge_lease(tmp_path, "exclusive.json", pid=dead, pid_start=None)
    forge_lease(tmp_path, "shared.0123456789abcdef.json", pid=dead, pid_start=None, token="0123456789abcdef")
    with caplog.at_level(logging.WARNING, logger="snowpipe.plumbing.lock"):
        with output_lock(tmp_path, EXCLUSIVE, "sim") as lease:
            assert lease.holder.pid == os.getpid()
    taken = [r.getMessage() for r in caplog.records if "taking over" in r.getMessage()]
    assert len(taken) == 2 and all(f"pid {dead}" in t and "has exited" in t for t in taken), taken


def test05_another_hosts_lease_is_taken_over_only_once_expired(tmp_path: Path,
                                                               caplog: pytest.LogCaptureFixture) -> None:
    """The other host's pid cannot be checked from here: only the lease's age counts."""
    now = time.time()
    forge_lease(tmp_path, "exclusive.json", host=OTHER_HOST, pid=4242, started=now - 30, renewed=now - 5)
    with pytest.raises(LockHeld, match=f"host {OTHER_HOST}, pid 4242"):
        with output_lock(tmp_path, SHARED, "render"):
            pass
    forge_lease(tmp_path, "exclusive.json", host=OTHER_HOST, pid=4242, started=now - 7200,
                renewed=now - lock.LEASE_TTL_S - 1)
    with caplog.at_level(logging.WARNING, logger="snowpipe.plumbing.lock"):
        with output_lock(tmp_path, EXCLUSIVE, "sim"):
            pass
    assert any(OTHER_HOST in r.getMessage() and "expired" in r.getMessage() for r in caplog.records)


def test06_wait_takes_the_lease_when_the_holder_finishes(tmp_path: Path) -> None:
    done, thread = held_in_thread(tmp_path, EXCLUSIVE, "sim")
    threading.Timer(0.5, done.set).start()
    started = time.monotonic()
    with output_lock(tmp_path, SHARED, "render", wait_s=20):
        waited = time.monotonic() - started
    thread.join()
    assert 0.5 <= waited < 10


def test07_a_shared_newcomer_that_withdraws_lets_the_exclusive_one_in(tmp_path: Path) -> None:
    """The tie rule: a shared lease that disappears within WITHDRAW_GRACE_S does not block. The
    exclusive one is taken only once the shared one has gone (0.3 s in), so it saw it, and
    before the grace ran out (when it would have been refused)."""
    path = lock.lock_dir(tmp_path) / "shared.feedfacefeedface.json"
    forge_lease(tmp_path, path.name, token="feedfacefeedface")
    started = time.monotonic()
    threading.Timer(0.3, path.unlink).start()
    with output_lock(tmp_path, EXCLUSIVE, "sim"):
        waited = time.monotonic() - started
        assert not path.exists()
    assert 0.3 <= waited < lock.WITHDRAW_GRACE_S, waited


def test08_renewal_updates_the_lease_and_notices_a_takeover(tmp_path: Path) -> None:
    with output_lock(tmp_path, EXCLUSIVE, "sim") as lease:
        first = lease.holder.renewed
        time.sleep(0.01)
        lease.renew()
        assert lock.holders(tmp_path)[0].renewed > first
        lease.check()
        forge_lease(tmp_path, "exclusive.json", host=OTHER_HOST, token="0000000000000000")
        lease.renew()
        with pytest.raises(LockLost, match=f"taken over by snowpipe sim on host {OTHER_HOST}"):
            lease.check()
    assert lock.holders(tmp_path)[0].host == OTHER_HOST, "releasing never removes someone else's lease"


def test09_a_nested_lock_in_one_thread_is_the_outer_one(tmp_path: Path) -> None:
    """`run` holds the exclusive lease while its sim, render and dailies take theirs."""
    with output_lock(tmp_path, EXCLUSIVE, "run") as outer:
        with output_lock(tmp_path, SHARED, "render") as inner:
            assert inner is outer
        with lock.output_locks([(tmp_path / ".", SHARED), (tmp_path, EXCLUSIVE)], "dailies"):
            assert len(lock.holders(tmp_path)) == 1


# ---- the verbs ------------------------------------------------------------------------------


def test10_a_second_sim_exits_2_naming_the_holder_and_changes_nothing(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = start_frozen_sim(out, "publish:2")
    try:
        before = snapshot(out)
        second = sim(out, "--restart", "--set", "snow.seed=2")
        assert second.returncode == 2, second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1, lines
        assert f"host {socket.gethostname()}, pid {first.pid}" in lines[0] and "started 20" in lines[0]
        assert snapshot(out) == before
    finally:
        code, err = resume(first)
    assert code == 0, err
    assert_same_outputs(reference, out)


def test11_after_sigkill_the_next_sim_takes_over_and_resumes_identically(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    killed = sim(out, env={"SNOWPIPE_TEST_KILL_AT": "checkpoint:2"})
    assert killed.returncode == -signal.SIGKILL
    (stale,) = lock.holders(out)
    resumed = sim(out)
    assert resumed.returncode == 0, resumed.stderr
    assert f"taking over the exclusive lock of snowpipe sim on host {stale.host}, pid {stale.pid}" in resumed.stderr
    assert "resuming after frame 1" in resumed.stderr
    assert_same_outputs(reference, out)
    assert not (out / lock.PUBLISHING_MARK).exists() and not lock.lock_dir(out).exists()


def test12_an_expired_lease_from_another_host_is_taken_over(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    forge_lease(out, "exclusive.json", host=OTHER_HOST, pid=4242, started=time.time() - 7200,
                renewed=time.time() - 3600)
    run = sim(out)
    assert run.returncode == 0, run.stderr
    assert f"host {OTHER_HOST}, pid 4242" in run.stderr and "expired" in run.stderr
    assert_same_outputs(reference, out)


def test13_parallel_render_chunks_share_the_folder_and_keep_sim_out(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    # A chunk held from here for the whole test: every other chunk runs beside a live one.
    done, thread = held_in_thread(out, SHARED)
    try:
        chunks = [subprocess.Popen([sys.executable, "-m", "snowpipe", "render", str(DEMO), "--out", str(out),
                                    *SETTINGS, *RENDER, "--frames", f"{f}-{f}"], cwd=REPO, text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE) for f in (1, 2, 3)]
        results = [(c.wait(timeout=600), c.stderr.read()) for c in chunks]
        assert [code for code, _ in results] == [0, 0, 0], [err for _, err in results]
        refused = sim(out, "--restart")
        assert refused.returncode == 2 and "snowpipe render" in refused.stderr, refused.stderr
    finally:
        done.set()
        thread.join()
    for name in ("buildup.0001", "buildup.0002", "buildup.0003", "turntable.0001"):
        assert (out / "render" / f"{name}.exr").is_file() and (out / "render" / f"{name}.json").is_file()


def test14_render_while_sim_publishes_refuses_or_waits_for_the_whole_range(reference: Path,
                                                                          tmp_path: Path) -> None:
    """Seed 2 republishes over seed 1; frozen between frame 2's VDB and its layer, the folder
    mixes the two. A render refuses it, or with --wait renders only after the assembly."""
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    publisher = start_frozen_sim(out, "publish:2", "--restart", "--set", "snow.seed=2")
    waiting = None
    try:
        refused = render(out)
        assert refused.returncode == 2, refused.stderr
        assert f"pid {publisher.pid}" in refused.stderr and "snowpipe sim" in refused.stderr
        assert not (out / "render").exists()
        with pytest.raises(OutputError, match=f"pid {publisher.pid}.* is publishing it now"):
            lock.check_published(out)  # what handoff, which takes no lock, is told
        waiting = subprocess.Popen([sys.executable, "-m", "snowpipe", "render", str(DEMO), "--out", str(out),
                                    *SETTINGS, *RENDER, "--wait", "300"], cwd=REPO, text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        time.sleep(1.0)
        assert waiting.poll() is None, waiting.communicate()[1]
    finally:
        code, err = resume(publisher)
    assert code == 0, err
    _, err = waiting.communicate(timeout=600)
    assert waiting.returncode == 0, err
    # Rendered from the finished publish: its sidecars match the final files, so nothing is stale.
    again = render(out)
    assert again.returncode == 0 and "render: 0 rendered, 4 up to date" in again.stderr, again.stderr


def test15_a_sim_killed_mid_publish_leaves_a_folder_render_refuses(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    killed = sim(out, "--restart", "--set", "snow.seed=2", env={"SNOWPIPE_TEST_KILL_AT": "publish:2"})
    assert killed.returncode == -signal.SIGKILL
    refused = render(out)
    assert refused.returncode == 2 and "stopped before assembling it" in refused.stderr, refused.stderr
    assert not (out / "render").exists()
    resumed = sim(out, "--set", "snow.seed=2")
    assert resumed.returncode == 0, resumed.stderr
    lock.check_published(out)  # consistent again
    assert json.loads((out / "stats.json").read_text())["settings"]["snow"]["seed"] == 2


def test16_run_holds_the_folder_through_its_own_render_and_dailies(tmp_path: Path) -> None:
    """`run` nests render's shared and dailies' locks inside its exclusive one; a second
    dailies on the same page folder is refused while one holds it."""
    from snowpipe.cli.dailies import dailies_page
    from snowpipe.cli.run import run_shot

    out = tmp_path / "out"
    overrides = ["grid.resolution=24", "shot.frames=[1,3]", "render.resolution=16", "render.spp=1",
                 "render.turntable_frames=1"]
    page = run_shot(DEMO, out, overrides, threads=2)
    assert page == out / "dailies" / "index.html" and page.is_file()
    assert (out / "render" / "turntable.mp4").is_file()
    assert not lock.lock_dir(out).exists() and not lock.lock_dir(out / "dailies").exists()
    done, thread = held_in_thread(out / "dailies", EXCLUSIVE, "dailies")
    try:
        with pytest.raises(LockHeld, match="snowpipe dailies"):
            dailies_page([out], out / "dailies")
    finally:
        done.set()
        thread.join()


def test17_an_unreadable_lease_counts_as_live_until_its_mtime_is_a_ttl_old(tmp_path: Path) -> None:
    """A damaged (or, for another user, unreadable) lease cannot name its pid: only its age counts."""
    path = lock.lock_dir(tmp_path) / "exclusive.json"
    path.parent.mkdir()
    path.write_text("{not json")
    with pytest.raises(LockHeld, match=r"unreadable lease exclusive.json.* user \w+"):
        with output_lock(tmp_path, EXCLUSIVE, "sim"):
            pass
    old = time.time() - lock.LEASE_TTL_S - 5
    os.utime(path, (old, old))
    with output_lock(tmp_path, EXCLUSIVE, "sim") as lease:
        assert lock.holders(tmp_path)[0].token == lease.holder.token


def test18_the_last_holder_sweeps_a_dead_shared_lease(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A render chunk killed on this host leaves its shared lease; the next chunk to finish
    removes it, so a finished folder has no lock folder and a sim elsewhere need not wait out the
    TTL. A live holder's lease stays."""
    dead = exited_pid()
    forge_lease(tmp_path, "shared.0123456789abcdef.json", pid=dead, pid_start=None, token="0123456789abcdef")
    with caplog.at_level(logging.WARNING, logger="snowpipe.plumbing.lock"):
        with output_lock(tmp_path, SHARED, "render"):
            pass
    assert not lock.lock_dir(tmp_path).exists()
    assert any(f"pid {dead}" in r.getMessage() for r in caplog.records)
    done, thread = held_in_thread(tmp_path, SHARED)
    try:
        with output_lock(tmp_path, SHARED, "render"):
            pass
        assert len(list(lock.lock_dir(tmp_path).glob("shared.*.json"))) == 1, "the live lease stays"
    finally:
        done.set()
        thread.join()


def test19_sigterm_stops_a_render_with_exit_3_and_releases_its_lease(reference: Path, tmp_path: Path) -> None:
    """A farm preempts a render chunk with SIGTERM: it unwinds like Ctrl-C, exit 3 naming the
    signal, and leaves no lease (it died on the signal, lease and all)."""
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    proc = subprocess.Popen([sys.executable, "-m", "snowpipe", "render", str(DEMO), "--out", str(out), *SETTINGS,
                             "--res", "64", "--spp", "16", "--turntable", "24"], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list((out / "render").glob("*.exr")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the render ended before it could be stopped"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 3 and "interrupted by SIGTERM" in err, err
    assert not lock.lock_dir(out).exists()


def test20_dailies_on_a_folder_a_first_sim_is_writing_names_that_sim(tmp_path: Path) -> None:
    """Nothing is published yet while the first sim into a folder runs: dailies must say that
    sim holds it (as render does), not that the folder was never simulated."""
    out = tmp_path / "out"
    publisher = start_frozen_sim(out, "publish:2")
    try:
        refused = subprocess.run([sys.executable, "-m", "snowpipe", "dailies", str(out), "--out",
                                  str(tmp_path / "page")], cwd=REPO, capture_output=True, text=True, timeout=120)
        assert refused.returncode == 2 and f"pid {publisher.pid}" in refused.stderr, refused.stderr
        assert "run `snowpipe sim` into it first" not in refused.stderr
        assert not (tmp_path / "page").exists()
    finally:
        code, err = resume(publisher)
    assert code == 0, err
