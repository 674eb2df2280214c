"""Saves that do not finish (docs/design.md §7; docs/checkpoints.md): saves that fail (a file where the directory
should be, an unwritable directory, a full disk midway, a second writer) raise a clear
CheckpointError and lose nothing saved before; and the writer SIGKILLed at random moments,
60 times in a row.

After every kill the store, in this process, must load a valid checkpoint once any save
has completed: the one `latest` names, which is the last save that returned or a newer one
killed after its pointer moved but before it could say so; never an older one, never one
skipped as damaged, and its content must match its sequence number. No `ckpt-*` directory
on disk may ever be incomplete, and no sequence number is ever used twice.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import logging
import os
import random
import selectors
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

import controller.checkpoint.store as store_module
from controller.checkpoint.format import checkpoint_name
from controller.checkpoint.store import (
    CheckpointError,
    CheckpointStore,
    LoadedCheckpoint,
)
from controller.errors import UserInputError
from tests.checkpoint_crash_writer import MEMORY_FRAMES, MODEL_ID, content
from tests.checkpoint_helpers import assert_content as assert_saved_content
from tests.checkpoint_helpers import checkpoint_dirs, new_store, save_k

# -- failed saves: a clear CheckpointError, nothing already saved is lost ----------------------

def assert_intact(store: CheckpointStore, directory: Path, k: int) -> None:
    assert not [p.name for p in directory.iterdir() if p.name.startswith(".tmp-") or p.name == "latest.tmp"]
    loaded = store.load_latest()
    assert loaded is not None and loaded.sequence == k and loaded.skipped == ()
    assert_saved_content(loaded, k)


def test_a_file_where_the_directory_should_be(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "checkpoints"
    path.write_text("a file")
    store = new_store(path)
    with pytest.raises(CheckpointError, match=f"cannot save a checkpoint in {path}: the path exists and is "
                                              f"not a directory") as raised:
        save_k(store, 1)
    assert raised.value.directory == path and not isinstance(raised.value, UserInputError)
    with caplog.at_level(logging.WARNING):
        assert store.load_latest() is None
    assert "is not a directory" in caplog.text
    with pytest.raises(CheckpointError, match="creating the directory: Not a directory"):
        save_k(new_store(path / "below"), 1)


@contextmanager
def unwritable(path: Path):
    """A directory no one may add entries to: chmod for a user, the immutable flag for root
    (root ignores permission bits)."""
    if os.geteuid() != 0:
        path.chmod(0o555)
        try:
            yield
        finally:
            path.chmod(0o755)
        return
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(path)], check=False,
                                                        capture_output=True).returncode != 0:
        pytest.skip("running as root without a working chattr +i: cannot make a directory unwritable")
    try:
        yield
    finally:
        subprocess.run(["chattr", "-i", str(path)], check=True)


def test_an_unwritable_directory(store: CheckpointStore, directory: Path) -> None:
    save_k(store, 1)
    save_k(store, 2)
    with unwritable(directory):
        with pytest.raises(CheckpointError, match=f"cannot save a checkpoint in {directory}: creating the "
                                                  f"temporary directory: (Permission denied|Operation not permitted)"):
            save_k(store, 3)
        assert store.load_latest().sequence == 2
    assert_intact(store, directory, 2)
    save_k(store, 3)                      # writable again: saving simply resumes
    assert_intact(store, directory, 3)


def full_disk_on(target: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The write of `target` puts half its bytes on disk, then the disk is full."""
    real = store_module.write_synced

    def write(path: Path, data: bytes, *, replace: bool = False) -> None:
        if path.name != target:
            return real(path, data, replace=replace)
        with open(path, "wb") as fh:
            fh.write(data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(store_module, "write_synced", write)


@pytest.mark.parametrize("target", ["weights.npz", "replay.npz", "meta.json", "manifest.json", "latest.tmp"])
def test_a_full_disk_midway(store: CheckpointStore, directory: Path, monkeypatch: pytest.MonkeyPatch,
                            target: str) -> None:
    save_k(store, 1)
    save_k(store, 2)
    full_disk_on(target, monkeypatch)
    stage = "moving the latest pointer to ckpt-00000003" if target == "latest.tmp" else f"writing {target}"
    with pytest.raises(CheckpointError, match=f"in {directory}: {stage}: No space left on device "
                                              r"\[ENOSPC\]") as raised:
        save_k(store, 3)
    assert raised.value.cause.endswith("[ENOSPC]") and isinstance(raised.value.__cause__, OSError)
    assert checkpoint_dirs(directory) == ["ckpt-00000001", "ckpt-00000002"]
    assert (directory / "latest").read_text() == "ckpt-00000002\n"
    assert_intact(store, directory, 2)
    monkeypatch.undo()                    # space again: the next save takes the next number
    assert save_k(store, 3).name == "ckpt-00000003"
    assert_intact(store, directory, 3)


def test_a_second_writer_process_is_refused(store: CheckpointStore, directory: Path) -> None:
    save_k(store, 1)
    fd = os.open(directory / ".lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)    # another open file holds it, as another process would
        with pytest.raises(CheckpointError, match="another process holds the writer lock"):
            save_k(store, 2)
    finally:
        os.close(fd)
    assert_intact(store, directory, 1)


# -- SIGKILL at random moments -----------------------------------------------------------------

KILLS = 60
WRITER = Path(__file__).with_name("checkpoint_crash_writer.py")
ROOT = WRITER.parent.parent


def start_writer(directory: Path) -> subprocess.Popen:
    # unbuffered: communicate() reads the pipe's fd, so bytes a buffered readline took ahead would be lost
    return subprocess.Popen([sys.executable, str(WRITER), str(directory)], cwd=ROOT, bufsize=0,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_ready(proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Until the writer has imported everything: the random delay then falls on saves."""
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            raise AssertionError(f"the writer did not start within {timeout_s} s")
    line = proc.stdout.readline()
    assert line == b"ready\n", (line, proc.stderr.read() if proc.poll() is not None else b"")


def saved_sequences(stdout: bytes) -> list[int]:
    lines = stdout.decode().splitlines(keepends=True)
    assert not [line for line in lines if line.startswith("error")], lines
    return [int(line.split("ckpt-")[1]) for line in lines if line.startswith("saved ") and line.endswith("\n")]


def assert_every_checkpoint_complete(directory: Path) -> None:
    """The protocol never shows a half-written checkpoint under a ckpt-* name."""
    for path in directory.glob("ckpt-*"):
        manifest = json.loads((path / "manifest.json").read_text())
        for name, entry in manifest["files"].items():
            data = (path / name).read_bytes()
            assert (len(data), hashlib.sha256(data).hexdigest()) == (entry["size"], entry["sha256"]), path / name


def assert_content(loaded: LoadedCheckpoint) -> None:
    groups, meta = content(loaded.sequence)
    assert loaded.meta == meta
    for group, arrays in groups.items():
        assert loaded.groups[group].keys() == arrays.keys()
        for key, value in arrays.items():
            assert loaded.groups[group][key].dtype == value.dtype
            np.testing.assert_array_equal(loaded.groups[group][key], value)


@pytest.mark.slow    # about 15 s here (60 kills): out of make test-fast
def test_sigkill_while_writing_never_loses_the_last_saved_checkpoint(tmp_path: Path) -> None:
    directory = tmp_path / "checkpoints"
    store = CheckpointStore(directory, MODEL_ID, MEMORY_FRAMES)
    rng = random.Random(20180611)
    last_saved, last_loaded, loaded_after_kill, mid_write, unannounced = 0, 0, 0, 0, 0
    started = time.monotonic()
    for kill in range(KILLS):
        proc = start_writer(directory)
        try:
            wait_ready(proc)
            time.sleep(rng.uniform(0.003, 0.2))
            proc.send_signal(signal.SIGKILL)
            stdout, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL, (kill, proc.returncode, stderr.decode()[-2000:])
        saved = saved_sequences(stdout)
        assert saved == list(range(saved[0], saved[0] + len(saved))) if saved else True
        assert not saved or saved[0] > max(last_saved, last_loaded), (kill, last_saved, last_loaded, saved)
        last_saved = max([last_saved, *saved])
        leftovers = [p.name for p in directory.iterdir() if p.name.startswith(".tmp-")] if directory.exists() else []
        mid_write += bool(leftovers)
        assert_every_checkpoint_complete(directory) if directory.exists() else None

        loaded = store.load_latest()
        if last_saved == 0:   # no save returned yet; the first may have got as far as its rename
            assert loaded is None or loaded.sequence == 1, (kill, loaded)
            continue
        assert loaded is not None, (kill, last_saved, sorted(os.listdir(directory)))
        assert loaded.sequence >= last_saved, (kill, last_saved, loaded.path)
        assert (directory / "latest").read_text() == f"{loaded.path.name}\n"
        assert loaded.skipped == (), (kill, loaded.skipped)
        assert_content(loaded)
        loaded_after_kill += 1
        unannounced += loaded.sequence > last_saved
        last_loaded = loaded.sequence
    elapsed = time.monotonic() - started
    print(f"{KILLS} kills in {elapsed:.1f} s; newest save to return: {last_saved}; {loaded_after_kill} loads checked; "
          f"{mid_write} kills left a temporary directory; {unannounced} loaded a save killed before it reported")
    assert loaded_after_kill >= KILLS - 5 and last_saved >= KILLS // 2   # the kills did fall among saves
    # Pruning keeps up across kills. A kill between a save's commit and its pruning leaves one
    # checkpoint too many, and on a busy machine the last kills can each land there (5 left for a
    # keep of 3 was seen); the next save that completes prunes every one of them.
    sequence = max(store.sequences()) + 1
    assert store.save(*content(sequence)).name == checkpoint_name(sequence)
    assert len(list(directory.glob("ckpt-*"))) == store.keep
    assert not [p.name for p in directory.iterdir() if p.name.startswith(".tmp-")]
