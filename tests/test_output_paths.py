"""controller.validation's output-path checks and atomic write: what every command (and the
ROS node) runs before its work, so a long run never ends in "cannot write" (issue 14)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from controller.errors import UserInputError
from controller.validation import check_output_dir, check_output_file, write_atomic


def test_a_directory_is_created_with_its_parents(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b"
    assert check_output_dir(target, "--out") == target and target.is_dir()
    assert list(target.iterdir()) == [], "the write probe is removed"


def test_a_file_where_a_directory_is_expected_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("keep me")
    with pytest.raises(UserInputError, match=r"^--keep .*/f: expected a directory, found a file$"):
        check_output_dir(tmp_path / "f", "--keep")
    with pytest.raises(UserInputError, match="cannot create the directory"):
        check_output_dir(tmp_path / "f" / "sub", "--out")
    assert (tmp_path / "f").read_text() == "keep me"


def test_a_file_path_needs_an_existing_writable_directory(tmp_path: Path) -> None:
    assert check_output_file(tmp_path / "r.json", "--out") == tmp_path / "r.json"
    assert not (tmp_path / "r.json").exists(), "checked, not written"
    with pytest.raises(UserInputError, match=r"--out .*/new/r.json: directory .*/new does not exist"):
        check_output_file(tmp_path / "new" / "r.json", "--out")
    assert not (tmp_path / "new").exists()
    check_output_file(tmp_path / "new" / "r.json", "--out", create_parent=True)
    assert (tmp_path / "new").is_dir()
    with pytest.raises(UserInputError, match="expected a file path, found a directory"):
        check_output_file(tmp_path, "--out", force=True)


def test_an_existing_file_needs_force(tmp_path: Path) -> None:
    target = tmp_path / "m.onnx"
    target.write_text("keep me")
    with pytest.raises(UserInputError, match=r"m.onnx: the file exists; pass --force to overwrite it"):
        check_output_file(target, "--out")
    assert check_output_file(target, "--out", force=True) == target
    assert target.read_text() == "keep me"


def test_a_device_or_other_non_file_is_never_a_target() -> None:
    with pytest.raises(UserInputError, match="expected a regular file path"):
        check_output_file(Path(os.devnull), "--out", force=True)


def test_write_atomic_replaces_whole_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "e.json"
    write_atomic(target, "old\n")
    write_atomic(target, b"new\n")
    assert target.read_text() == "new\n" and [p.name for p in tmp_path.iterdir()] == ["e.json"]
    assert target.stat().st_mode & 0o777 == 0o644


def test_a_failed_write_leaves_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "e.json"
    write_atomic(target, "old\n")
    with pytest.raises(TypeError):
        write_atomic(target, 42)  # type: ignore[arg-type]
    assert target.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["e.json"]


def test_write_atomic_takes_a_writer_and_leaves_a_file_others_can_read(tmp_path: Path) -> None:
    """A figure's savefig writes through it too; mkstemp's 0600 is not what a result file gets."""
    target = tmp_path / "figure.png"
    write_atomic(target, lambda fh: fh.write(b"\x89PNG fake"))
    assert target.read_bytes() == b"\x89PNG fake"
    assert target.stat().st_mode & 0o777 == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["figure.png"]

    def broken(fh) -> None:
        fh.write(b"half")
        raise RuntimeError("the figure failed")

    with pytest.raises(RuntimeError):
        write_atomic(target, broken)
    assert target.read_bytes() == b"\x89PNG fake" and [p.name for p in tmp_path.iterdir()] == ["figure.png"]
