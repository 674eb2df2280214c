"""The on-disk format of the robot's checkpoints (docs/design.md §7): names, encoding, manifest, checks.

Pure functions over bytes and dicts, and the few disk primitives (a synced write, a directory
fsync) that `store.py` composes into an atomic save. A
checkpoint is a directory `ckpt-<8-digit sequence>/` holding one `<group>.npz` per group of
arrays, `meta.json` (counters, ε step, RNG state, mode: JSON only) and `manifest.json`, which
names every other file with its size and sha256. Arrays are read back with
`allow_pickle=False` only, so a checkpoint can never run code: an object array is refused.

Everything read from disk is untrusted: a check that fails raises `DamagedCheckpoint` whose
message is the exact reason, so the store can log it and fall back to an older checkpoint.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import re
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_VERSION = 1
CHECKPOINT_PREFIX = "ckpt-"
SEQUENCE_DIGITS = 8          # 10^8 saves: at one a minute, 190 years
MANIFEST = "manifest.json"
META = "meta.json"
LATEST = "latest"
LATEST_TEMP = "latest.tmp"
TEMP_PREFIX = ".tmp-"        # crashed writes and checkpoints being deleted; never loaded
WRITER_LOCK = ".lock"
MAX_MANIFEST_BYTES = 1 << 20

_CHECKPOINT_NAME = re.compile(r"ckpt-([0-9]{8,18})\Z")
_GROUP_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}\Z")
_FILE_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}\.(npz|json)\Z")
_SHA256 = re.compile(r"[0-9a-f]{64}\Z")
# np.savez(file, *args, allow_pickle=..., **kwds) would take these keys as its own arguments.
_RESERVED_KEYS = frozenset({"file", "allow_pickle"})


class DamagedCheckpoint(Exception):
    """A checkpoint that must not be loaded; the message says why."""


@dataclass(frozen=True)
class Expected:
    """What a checkpoint must have been made for to be loadable by this controller."""

    format_version: int
    model_id: str
    memory_frames: int


@dataclass(frozen=True)
class FileEntry:
    size: int
    sha256: str


@dataclass(frozen=True)
class Manifest:
    created: str
    files: dict[str, FileEntry]


def checkpoint_name(sequence: int) -> str:
    return f"{CHECKPOINT_PREFIX}{sequence:0{SEQUENCE_DIGITS}d}"


def parse_sequence(name: str) -> int | None:
    """The sequence number of a checkpoint directory's name, None for any other name (also
    for a non-canonical spelling such as ckpt-007, so one number has one path)."""
    match = _CHECKPOINT_NAME.match(name)
    if not match or checkpoint_name(int(match.group(1))) != name:
        return None
    return int(match.group(1))


def sha256_hex(data: bytes | memoryview) -> str:
    return hashlib.sha256(data).hexdigest()


# -- writing ---------------------------------------------------------------------------

def check_groups(groups: dict[str, dict[str, np.ndarray]]) -> None:
    """Refuse what could not be saved and read back exactly (a programming error: raises)."""
    if not isinstance(groups, dict):
        raise TypeError(f"groups: expected a dict of name -> dict of arrays, found {type(groups).__name__}")
    for group, arrays in groups.items():
        if not isinstance(group, str) or not _GROUP_NAME.match(group):
            raise ValueError(f"group name {group!r}: expected lower-case letters, digits and _ "
                             f"(a file name), starting with a letter")
        if not isinstance(arrays, dict):
            raise TypeError(f"groups[{group!r}]: expected a dict of name -> array, "
                            f"found {type(arrays).__name__}")
        for key, value in arrays.items():
            where = f"groups[{group!r}][{key!r}]"
            if not isinstance(key, str) or not key or "\0" in key or key in _RESERVED_KEYS:
                raise ValueError(f"{where}: expected a non-empty array name other than "
                                 f"{sorted(_RESERVED_KEYS)}")
            if not isinstance(value, np.ndarray):
                raise TypeError(f"{where}: expected a numpy array, found {type(value).__name__}")
            if value.dtype.hasobject:
                raise TypeError(f"{where}: dtype {value.dtype} holds Python objects, which only "
                                f"pickle could store; expected a numeric or bool array")


def encode_npz(arrays: dict[str, np.ndarray]) -> bytes:
    """An uncompressed .npz (np.savez) in memory: hashed and written in one piece."""
    buffer = io.BytesIO()
    # numpy's stub reads **arrays as its allow_pickle: bool keyword; these keys are array names.
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    return buffer.getvalue()


def encode_meta(meta: dict[str, Any]) -> bytes:
    """Strict JSON that must read back equal: a tuple, a numpy scalar or NaN is refused
    here, at save time, rather than found changed after a resume."""
    if not isinstance(meta, dict):
        raise TypeError(f"meta: expected a dict, found {type(meta).__name__}")
    try:
        text = json.dumps(meta, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"meta: expected JSON data (dict, list, str, int, finite float, bool, "
                         f"None): {exc}") from exc
    if json.loads(text) != meta:
        raise ValueError("meta: does not read back equal from JSON (a tuple or a non-string key?)")
    return text.encode("utf-8")


def build_manifest(files: dict[str, bytes], expected: Expected, sequence: int, created: str) -> bytes:
    manifest = {
        "format_version": expected.format_version,
        "model_id": expected.model_id,
        "memory_frames": expected.memory_frames,
        "sequence": sequence,
        "created": created,
        "files": {name: {"size": len(data), "sha256": sha256_hex(data)} for name, data in files.items()},
    }
    return json.dumps(manifest, indent=1, sort_keys=True).encode("utf-8")


# -- reading: every failure is a DamagedCheckpoint with the reason -------------------------

def _integer(manifest: dict[str, Any], key: str) -> int:
    value = manifest.get(key)
    if not isinstance(value, int) or isinstance(value, bool):
        raise DamagedCheckpoint(f"{MANIFEST}: {key} = {value!r}, expected an integer")
    return value


def check_manifest(data: bytes, expected: Expected, sequence: int) -> Manifest:
    """The manifest, once it is found to belong to this controller."""
    manifest = _json_object(data, MANIFEST)
    version = _integer(manifest, "format_version")  # first: a newer format may differ in the rest
    if version > expected.format_version:
        raise DamagedCheckpoint(f"format version {version} is newer than this controller's "
                                f"{expected.format_version}")
    if version < 1:
        raise DamagedCheckpoint(f"format version {version}: expected 1 to {expected.format_version}")
    model_id = manifest.get("model_id")
    if model_id != expected.model_id:
        raise DamagedCheckpoint(f"model id {model_id!r} does not match this controller's "
                                f"{expected.model_id!r}")
    frames = _integer(manifest, "memory_frames")
    if frames != expected.memory_frames:
        raise DamagedCheckpoint(f"made with memory_frames = {frames}, this controller runs "
                                f"memory_frames = {expected.memory_frames}")
    found = _integer(manifest, "sequence")
    if found != sequence:
        raise DamagedCheckpoint(f"{MANIFEST}: sequence {found} does not match the directory's {sequence}")
    files = manifest.get("files")
    if not isinstance(files, dict) or META not in files:
        raise DamagedCheckpoint(f"{MANIFEST}: expected a files table naming {META}, found {files!r:.80}")
    created = manifest.get("created")
    return Manifest(created if isinstance(created, str) else "",
                    {name: _file_entry(name, entry) for name, entry in files.items()})


def _file_entry(name: Any, entry: Any) -> FileEntry:
    if not isinstance(name, str) or not _FILE_NAME.match(name) or name == MANIFEST:
        raise DamagedCheckpoint(f"{MANIFEST}: file name {name!r} is not a checkpoint file name")
    if not isinstance(entry, dict):
        raise DamagedCheckpoint(f"{MANIFEST}: entry of {name}: expected an object, found {entry!r:.80}")
    size, digest = entry.get("size"), entry.get("sha256")
    if not isinstance(size, int) or isinstance(size, bool) or size < 0:
        raise DamagedCheckpoint(f"{MANIFEST}: size of {name} = {size!r}, expected an integer >= 0")
    if not isinstance(digest, str) or not _SHA256.match(digest):
        raise DamagedCheckpoint(f"{MANIFEST}: sha256 of {name} = {digest!r:.80}, expected 64 hex digits")
    return FileEntry(size, digest)


def check_size(name: str, size: int, entry: FileEntry) -> None:
    if size != entry.size:
        hint = " (truncated)" if size < entry.size else ""
        raise DamagedCheckpoint(f"{name} has {size} bytes, the manifest says {entry.size}{hint}")


def check_content(name: str, data: bytes, entry: FileEntry) -> None:
    check_size(name, len(data), entry)
    digest = sha256_hex(data)
    if digest != entry.sha256:
        raise DamagedCheckpoint(f"{name}: sha256 {digest[:16]}... does not match the manifest's "
                                f"{entry.sha256[:16]}...")


def decode_npz(name: str, data: bytes) -> dict[str, np.ndarray]:
    """The arrays of a .npz, read with allow_pickle=False: an object array or pickled data
    raises instead of being unpickled."""
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise DamagedCheckpoint(f"{name}: expected an .npz archive, found a single "
                                    f"{type(loaded).__name__}")
        with loaded:
            return {key: loaded[key] for key in loaded.files}
    except DamagedCheckpoint:
        raise
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        if "pickle" in str(exc):  # numpy's own text suggests loading it unsafely: not on a robot
            raise DamagedCheckpoint(f"{name}: holds pickled data (an object array or a pickle), "
                                    f"refused by np.load(allow_pickle=False); never unpickled") from None
        raise DamagedCheckpoint(f"{name}: refused by np.load(allow_pickle=False): {exc}") from None


def _json_object(data: bytes, name: str) -> dict[str, Any]:
    """A file's bytes as a JSON object, or DamagedCheckpoint naming the file."""
    try:
        value = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise DamagedCheckpoint(f"{name} is not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise DamagedCheckpoint(f"{name}: expected a JSON object, found {type(value).__name__}")
    return value


def decode_meta(data: bytes) -> dict[str, Any]:
    return _json_object(data, META)


# -- disk primitives ---------------------------------------------------------------------

def os_cause(action: str, exc: OSError) -> str:
    code = errno.errorcode.get(exc.errno, str(exc.errno)) if exc.errno else type(exc).__name__
    return f"{action}: {exc.strerror or exc} [{code}]"


def write_synced(path: Path, data: bytes, *, replace: bool = False) -> None:
    """Write all of data and fsync it; a fresh file unless replace (for latest.tmp)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC | (os.O_TRUNC if replace else os.O_EXCL)
    fd = os.open(path, flags, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]  # os.write may write less than asked
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_directory(path: Path) -> None:
    """Make the directory's entries (a new file, a rename) survive power loss."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_path(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def file_size(path: Path) -> int:
    try:
        return os.stat(path).st_size
    except FileNotFoundError:
        raise DamagedCheckpoint(f"{path.name} is missing") from None
    except OSError as exc:
        raise DamagedCheckpoint(os_cause(f"reading {path.name}", exc)) from None


def read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DamagedCheckpoint(f"{path.name} is missing") from None
    except OSError as exc:
        raise DamagedCheckpoint(os_cause(f"reading {path.name}", exc)) from None
