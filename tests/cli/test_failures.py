"""Nothing lost, every failure named: one run per folder, partial writes removed, a resume that would
change its run refused, outputs checked before an evaluation, numbers that cannot work refused, hosts
that never come named within a bounded time."""
import os
import socket
import subprocess
import sys
import time

import pytest
from helpers import ROOT, TINY, assert_clean_error, cli_env, inproc

HOLD = ("import sys, time; from jaxnav.train.lock import RunLock; lock = RunLock(sys.argv[1], '--out'); "
        "print('held', flush=True); time.sleep(float(sys.argv[2]))")


def holder(folder, seconds):
    """A process that holds the folder's run lock for `seconds`, started and holding when this returns."""
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), str(seconds)], stdout=subprocess.PIPE, text=True,
                         env=cli_env(), cwd=ROOT)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_run_in_a_folder_in_use_is_refused_and_a_dead_holder_frees_it(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    p = holder(out, 60)
    try:
        proc = inproc("train.py", *TINY, "--out", str(out))
        assert_clean_error(proc, f"--out {out}", "another run is writing there", f"pid {p.pid}")
        assert not (out / "checkpoint.ckpt").exists()
    finally:
        p.kill()
        p.wait()
    from jaxnav.train.lock import RunLock
    RunLock(str(out), "--out").release()  # the kernel let go of the killed holder's lock


@pytest.mark.slow
def test_a_resume_removes_partial_writes_and_refuses_flags_that_change_the_run(tmp_path):
    out = tmp_path / "run"
    assert inproc("train.py", *TINY, "--total-steps", "480", "--out", str(out)).returncode == 0
    before = (out / "metrics.csv").read_bytes()
    for flags, needle in ((["--disc-count", "3"], "--disc-count 3 (the run: 0)"),
                          (["--map", "maze2.png"], "--map maze2.png (the run: room16.png)"),
                          (["--num-envs", "64"], "--num-envs 64 (the run: 16)"),
                          (["--guidance", "geodesic"], "--guidance geodesic (the run: euclidean)")):
        assert_clean_error(inproc("train.py", "--resume", str(out), *flags), f"--resume {out}", needle)
    assert (out / "metrics.csv").read_bytes() == before
    (out / ".tmp-abcdcheckpoint.ckpt").write_bytes(b"partial")
    proc = inproc("train.py", "--resume", str(out), "--total-steps", "640", "--num-envs", "16")  # unchanged: fine
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "removed" in proc.stderr and not list(out.glob(".tmp-*"))
    with pytest.raises(FileNotFoundError):
        os.stat(out / ".tmp-abcdcheckpoint.ckpt")


@pytest.mark.parametrize("flags,needle", [
    (["--collision-penalty", "inf"], "--collision-penalty must be a finite number"),
    (["--collision-penalty", "1e9"], "--collision-penalty must be in [0, 10,000]"),
    (["--actor-lr", "nan"], "--actor-lr must be a finite number"),
    (["--gamma", "inf"], "--gamma must be a finite number"),
    (["--disc-count", "2", "--disc-speed", "nan"], "--disc-speed must be in [0, 4]"),
    (["--num-processes", "0"], "--num-processes must be >= 1"),
    (["--coordinator", "notanaddress"], "--coordinator notanaddress: expected HOST:PORT"),
    (["--coordinator", "127.0.0.1:99999"], "expected HOST:PORT with a port in [1, 65535]"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--host-timeout", "0"], "--host-timeout"),
])
def test_train_refuses_numbers_that_cannot_work(tmp_path, flags, needle):
    proc = inproc("train.py", *TINY, *flags, "--out", str(tmp_path / "o"))
    assert_clean_error(proc, needle)
    assert not (tmp_path / "o").exists()


def test_eval_checks_its_outputs_before_the_episodes(tmp_path):
    taken = tmp_path / "file"
    taken.write_text("kept")
    (tmp_path / "d.gif").mkdir()
    base = ["--controller", "follow", "--map", "room16.png", "--episodes", "4", "--max-steps", "20"]
    for flags, needle in ((["--out", str(taken / "sub")], "--out"), (["--gif", str(tmp_path / "d.gif")], "is a folder"),
                          (["--out", str(tmp_path / "ev"), "--gif", str(taken / "a.gif")], "--gif")):
        proc = inproc("eval.py", *base, *flags, cwd=str(tmp_path))
        assert_clean_error(proc, needle)
        assert proc.stdout == ""  # refused before any episode ran
    assert taken.read_text() == "kept"


@pytest.mark.slow
def test_a_full_disk_during_training_is_one_line_and_the_last_checkpoint_stands(tmp_path, monkeypatch):
    """The first chunk's files are written, then the disk is full: one line names the file that could not
    be written and how to resume; the checkpoint left is the first chunk's, whole."""
    from jaxnav.train import checkpoint
    write, done = checkpoint.atomic_write, []

    def filling(path, data):
        if path.endswith(checkpoint.FILENAME) and checkpoint.FILENAME in done:
            raise OSError(28, "No space left on device", path)  # the second chunk's checkpoint
        done.append(os.path.basename(path))
        write(path, data)

    monkeypatch.setattr(checkpoint, "atomic_write", filling)
    out = tmp_path / "run"
    proc = inproc("train.py", *TINY, "--out", str(out))
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and last.startswith("error: cannot write")
    assert "No space left on device" in last and f"--resume {out}" in last and "checkpoint.ckpt" in last
    assert checkpoint.load(str(out)).extra["chunks"] == 1 and not list(out.glob(".tmp-*"))


def test_eval_prints_its_results_before_a_write_that_fails(tmp_path, monkeypatch):
    from jaxnav.train import checkpoint

    def full_disk(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint, "atomic_write", full_disk)
    proc = inproc("eval.py", "--controller", "follow", "--map", "room16.png", "--episodes", "4", "--max-steps", "20",
                  "--out", str(tmp_path / "ev"), cwd=str(tmp_path))
    assert_clean_error(proc, "--out", "No space left on device", "the results above stand")
    assert "success" in proc.stdout and "room16.png" in proc.stdout


def test_eval_refuses_meaningless_settings_and_files(tmp_path):
    base = ["--controller", "follow", "--map", "room16.png", "--episodes", "4", "--out", str(tmp_path / "ev")]
    assert_clean_error(inproc("eval.py", *base, "--controller", "replan", "--replan-window", "10000",
                              cwd=str(tmp_path)), "--replan-window must be in [0, 128]")
    same = tmp_path / "same.csv"
    same.write_text("3,3,3,3\n")
    assert_clean_error(inproc("eval.py", *base, "--scenarios", str(same), cwd=str(tmp_path)),
                       f"--scenarios {same}", "starts on its goal")
    binary = tmp_path / "pairs.csv"
    binary.write_bytes(bytes(range(256)) * 4)
    assert_clean_error(inproc("eval.py", *base, "--scenarios", str(binary), cwd=str(tmp_path)),
                       f"--scenarios {binary}", "not a text file")
    for value in ("nan", "-1"):
        assert_clean_error(inproc("eval.py", *base, "--min-goal-dist", value, cwd=str(tmp_path)), "--min-goal-dist")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_host_that_never_comes_is_named_within_the_timeout(tmp_path):
    """Process 0 of two, alone on loopback: it says whom it waits for, then ends with one line and exit 2
    a little after --host-timeout (JAX's own abort would come minutes later, with a C++ stack)."""
    cmd = [sys.executable, os.path.join(ROOT, "train.py"), *TINY, "--out", str(tmp_path / "o"),
           "--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2", "--process-id", "0",
           "--host-timeout", "4"]
    t = time.time()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90, env=cli_env(), cwd=ROOT)
    took = time.time() - t
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "waiting up to 4 s for the other 1 process(es)" in lines[0]
    assert lines[-1].startswith("error: --coordinator 127.0.0.1:") and "did not join within 4 s" in lines[-1]
    assert took < 60 and not (tmp_path / "o" / "checkpoint.ckpt").exists()


def test_a_lock_file_names_its_holder(tmp_path):
    p = holder(tmp_path, 30)
    try:
        text = (tmp_path / "run.lock").read_text()
        assert text.startswith(f"pid {p.pid} on {socket.gethostname()} since ")
    finally:
        p.kill()
        p.wait()
