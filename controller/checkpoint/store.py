"""The robot's crash-safe checkpoint store (docs/design.md §7); the format is in format.py beside it.

A save builds the checkpoint in `.tmp-ckpt-<seq>-*/` inside the store directory, writes and
fsyncs every file (the manifest last), fsyncs that directory, renames it to `ckpt-<seq>/`,
fsyncs the store directory, then moves the `latest` pointer (`latest.tmp`, fsync,
os.replace, fsync). Only then are checkpoints beyond the newest `keep` and leftovers of
crashed writes deleted. Power can fail at any instant: a load sees either a complete,
checksummed checkpoint or none under a `ckpt-*` name.

A load tries the checkpoint `latest` names, then the others, newest first. Each is checked
whole (manifest, model id, memory frames, format version, every file's size and sha256)
before any array is read, with allow_pickle=False; a bad one is logged at WARNING with its
path and the reason, and skipped. Damaged data never raises; a failed save raises
CheckpointError, which leaves every earlier checkpoint as it was.

One writer at a time: a lock serialises the threads of one store, and an flock on
`.lock` refuses a second process. `save` may run on a worker thread: hashing, write and
fsync release the GIL, and the rest yields it at CPython's 5 ms switch interval, so the
control loop keeps running (measured: docs/checkpoints.md).
"""

from __future__ import annotations

import fcntl
import logging
import os
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from controller.checkpoint.format import (
    FORMAT_VERSION,
    LATEST,
    LATEST_TEMP,
    MANIFEST,
    MAX_MANIFEST_BYTES,
    META,
    TEMP_PREFIX,
    WRITER_LOCK,
    DamagedCheckpoint,
    Expected,
    build_manifest,
    check_content,
    check_groups,
    check_manifest,
    check_size,
    checkpoint_name,
    decode_meta,
    decode_npz,
    encode_meta,
    encode_npz,
    file_size,
    fsync_directory,
    os_cause,
    parse_sequence,
    read_bytes,
    remove_path,
    write_synced,
)
from controller.validation import check_output_dir


class CheckpointError(Exception):
    """A checkpoint could not be saved (directory not writable, disk full, ...); every
    checkpoint saved before is intact. Not a UserInputError: that one ends the CLI with
    status 2, while the robot must catch this, report it and keep driving."""

    def __init__(self, directory: Path, cause: str) -> None:
        super().__init__(f"cannot save a checkpoint in {directory}: {cause}")
        self.directory = directory
        self.cause = cause


def check_store_directory(directory: str | os.PathLike[str], name: str = "checkpoint_dir") -> Path:
    """The store's directory, made if missing, checked at start (controller.validation.check_output_dir,
    the one output-directory check): a file there, a directory that cannot be made, or one that
    cannot be written in is a UserInputError naming `name`, not a failed save at every checkpoint
    while the robot drives on."""
    return check_output_dir(directory, f"{name} =")


@dataclass(frozen=True)
class SkippedCheckpoint:
    path: Path
    reason: str


@dataclass(frozen=True)
class LoadedCheckpoint:
    path: Path
    sequence: int
    created: str
    groups: dict[str, dict[str, np.ndarray]]
    meta: dict[str, Any]
    skipped: tuple[SkippedCheckpoint, ...]   # newer checkpoints passed over, with the reasons


class CheckpointStore:
    """Saves and loads the robot's learning state in one directory, for one model."""

    def __init__(self, directory: str | os.PathLike[str], model_id: str, memory_frames: int,
                 format_version: int = FORMAT_VERSION, keep: int = 3,
                 logger: logging.Logger | None = None) -> None:
        if not isinstance(model_id, str) or not model_id:
            raise ValueError(f"model_id = {model_id!r}: expected a non-empty string")
        for name, value, low in (("memory_frames", memory_frames, 0), ("format_version", format_version, 1),
                                 ("keep", keep, 1)):
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name} = {value!r}: expected an integer >= {low}")
        self.directory = Path(directory)
        self.keep = keep
        self._expected = Expected(format_version, model_id, memory_frames)
        self._log = logger or logging.getLogger(__name__)
        self._lock = threading.Lock()

    # -- saving ----------------------------------------------------------------------------

    def save(self, groups: dict[str, dict[str, np.ndarray]], meta: dict[str, Any]) -> Path:
        """Save `<group>.npz` for each group and meta.json; return the new checkpoint's path.

        Raises TypeError/ValueError for data that could not be read back exactly, and
        CheckpointError when the directory cannot take it (earlier checkpoints stay intact).
        The caller must not change the arrays until save returns (pass copies)."""
        check_groups(groups)
        files = {f"{group}.npz": encode_npz(arrays) for group, arrays in groups.items()}
        files[META] = encode_meta(meta)
        with self._lock:
            self._prepare_directory()
            with _FileLock(self.directory):
                return self._write(files)

    def _prepare_directory(self) -> None:
        directory = self.directory
        if directory.exists() and not directory.is_dir():
            raise CheckpointError(directory, "the path exists and is not a directory")
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CheckpointError(directory, os_cause("creating the directory", exc)) from exc

    def _write(self, files: dict[str, bytes]) -> Path:
        directory = self.directory
        try:
            sequence = max(self._listed_sequences(), default=0) + 1
        except OSError as exc:
            raise CheckpointError(directory, os_cause("listing the directory", exc)) from exc
        name = checkpoint_name(sequence)
        created = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
        manifest = build_manifest(files, self._expected, sequence, created)
        final = directory / name
        stage, tmp, renamed, committed = "creating the temporary directory", None, False, False
        try:
            tmp = Path(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{name}-", dir=directory))
            os.chmod(tmp, 0o755)  # mkdtemp's 0o700 would hide the checkpoint from other users' tools
            for file_name, data in [*files.items(), (MANIFEST, manifest)]:
                stage = f"writing {file_name}"
                write_synced(tmp / file_name, data)
            stage = "syncing the temporary directory"
            fsync_directory(tmp)
            stage = f"renaming the temporary directory to {name}"
            os.rename(tmp, final)
            renamed = True
            fsync_directory(directory)
            stage = f"moving the {LATEST} pointer to {name}"
            write_synced(directory / LATEST_TEMP, f"{name}\n".encode(), replace=True)
            os.replace(directory / LATEST_TEMP, directory / LATEST)
            committed = True   # from here the new checkpoint is the one to load
            fsync_directory(directory)
        except OSError as exc:
            self._undo(tmp, final if renamed and not committed else None)
            raise CheckpointError(directory, os_cause(stage, exc)) from exc
        self._log.info("checkpoint %s saved (%d bytes)", final, sum(map(len, files.values())) + len(manifest))
        self._clean(keep_newest=self.keep)
        return final

    def _undo(self, tmp: Path | None, renamed: Path | None) -> None:
        """A failed save leaves the store as it was: no new checkpoint, no temp files."""
        for path in (tmp, renamed, self.directory / LATEST_TEMP):
            if path is None or not os.path.lexists(path):
                continue
            try:
                remove_path(path)
            except OSError as exc:  # the next successful save removes it
                self._log.warning("could not remove %s after a failed save: %s", path, exc)

    def _clean(self, keep_newest: int) -> None:
        """Delete checkpoints older than the newest `keep_newest` and leftovers of crashed
        writes. An old checkpoint is first renamed to a .tmp- name, so a crash halfway
        through its deletion leaves a leftover, never a damaged ckpt-* to skip."""
        directory = self.directory
        old = sorted(self.sequences())[:-keep_newest]
        for sequence in old:
            name = checkpoint_name(sequence)
            try:
                os.rename(directory / name, directory / f"{TEMP_PREFIX}old-{name}")
                self._log.info("checkpoint %s deleted: keeping the newest %d", directory / name, keep_newest)
            except OSError as exc:
                self._log.warning("could not delete old checkpoint %s: %s", directory / name, exc)
        try:
            entries = os.listdir(directory)
        except OSError as exc:
            self._log.warning("could not list %s to remove leftovers: %s", directory, exc)
            entries = []
        for entry in entries:
            if entry.startswith(TEMP_PREFIX) or entry == LATEST_TEMP:
                try:
                    remove_path(directory / entry)
                except OSError as exc:
                    self._log.warning("could not remove leftover %s: %s", directory / entry, exc)

    # -- loading ---------------------------------------------------------------------------

    def sequences(self) -> list[int]:
        """Sequence numbers of the `ckpt-*` entries present, unverified, oldest first
        (none where the directory cannot be listed)."""
        try:
            return self._listed_sequences()
        except OSError:
            return []

    def _listed_sequences(self) -> list[int]:
        return sorted(s for s in map(parse_sequence, os.listdir(self.directory)) if s is not None)

    def load_latest(self) -> LoadedCheckpoint | None:
        """The newest checkpoint that verifies, or None (with the reason in the log)."""
        directory = self.directory
        if not directory.is_dir():
            how = "does not exist" if not os.path.lexists(directory) else "is not a directory"
            (self._log.info if how == "does not exist" else self._log.warning)(
                "no checkpoint loaded: the checkpoint directory %s %s", directory, how)
            return None
        try:
            sequences = self._listed_sequences()
        except OSError as exc:
            self._log.warning("no checkpoint loaded: %s", os_cause(f"listing {directory}", exc))
            return None
        skipped: list[SkippedCheckpoint] = []
        for sequence in self._load_order(sequences, skipped):
            path = directory / checkpoint_name(sequence)
            try:
                checkpoint = self._read(path, sequence, tuple(skipped))
            except DamagedCheckpoint as exc:
                self._log.warning("checkpoint %s skipped: %s", path, exc)
                skipped.append(SkippedCheckpoint(path, str(exc)))
                continue
            self._log.info("checkpoint %s loaded (sequence %d, %d skipped)", path, sequence, len(skipped))
            return checkpoint
        if skipped:
            self._log.warning("no valid checkpoint in %s: all %d skipped (%s)", directory, len(skipped),
                              "; ".join(f"{s.path.name}: {s.reason}" for s in skipped))
        else:
            self._log.info("no checkpoint loaded: %s holds none", directory)
        return None

    def _load_order(self, sequences: list[int], skipped: list[SkippedCheckpoint]) -> Iterator[int]:
        """The one `latest` names first (the last save that returned), then newest first.
        Problems with the pointer are logged and recorded in `skipped`."""
        sequences = sorted(sequences, reverse=True)
        pointer = self.directory / LATEST
        named = None
        try:
            text = pointer.read_text(encoding="utf-8").strip() if pointer.is_file() else None
        except (OSError, UnicodeDecodeError) as exc:
            text = f"<unreadable: {exc}>"
        if text is None:
            problem = f"{LATEST} is missing; choosing by sequence number" if sequences else None
        elif (named := parse_sequence(text)) is None:
            problem = f"{LATEST} names {text[:80]!r}, which is not a checkpoint name"
        elif named not in sequences:
            problem, named = f"{LATEST} names {text}, which does not exist", None
        else:
            problem = None
        if problem:
            self._log.warning("checkpoint pointer %s: %s", pointer, problem)
            skipped.append(SkippedCheckpoint(pointer, problem))
        if named is not None:
            yield named
        yield from (s for s in sequences if s != named)

    def _read(self, path: Path, sequence: int, skipped: tuple[SkippedCheckpoint, ...]) -> LoadedCheckpoint:
        """The whole checkpoint, checked before any array is decoded; DamagedCheckpoint if not."""
        if not path.is_dir():
            raise DamagedCheckpoint("not a directory")
        size = file_size(path / MANIFEST)
        if size > MAX_MANIFEST_BYTES:
            raise DamagedCheckpoint(f"{MANIFEST} has {size} bytes, more than {MAX_MANIFEST_BYTES}")
        manifest = check_manifest(read_bytes(path / MANIFEST), self._expected, sequence)
        contents = {}
        for name, entry in manifest.files.items():
            check_size(name, file_size(path / name), entry)  # before reading: a bad entry reads nothing huge
            contents[name] = read_bytes(path / name)
            check_content(name, contents[name], entry)
        groups = {name[:-len(".npz")]: decode_npz(name, data)
                  for name, data in contents.items() if name.endswith(".npz")}
        return LoadedCheckpoint(path, sequence, manifest.created, groups, decode_meta(contents[META]), skipped)


class _FileLock:
    """flock on the store's .lock file: a second writing process is refused, not interleaved.
    The kernel drops the lock when its holder dies, so a crash never leaves it held."""

    def __init__(self, directory: Path) -> None:
        self._directory = directory
        self._fd = -1

    def __enter__(self) -> None:
        try:
            self._fd = os.open(self._directory / WRITER_LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise CheckpointError(self._directory, os_cause(f"opening the writer lock {WRITER_LOCK}", exc)) from exc
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(self._fd)
            raise CheckpointError(self._directory, f"another process holds the writer lock {WRITER_LOCK} "
                                                   f"(one writer at a time): {exc.strerror}") from exc

    def __exit__(self, *_: object) -> None:
        os.close(self._fd)  # closing drops the flock
