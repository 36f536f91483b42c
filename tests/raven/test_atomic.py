"""raven.atomic: whole files or nothing, temporary files cleaned up, the caller's temporary names honoured."""

from __future__ import annotations

import os

import pytest

from raven.atomic import atomic_write_bytes, atomic_write_text, commit_temp_file


def test_writes_and_replaces_creating_the_parent(tmp_path):
    path = tmp_path / "a" / "b" / "x.json"
    assert atomic_write_text(path, "one") == path
    atomic_write_text(path, "two")
    assert path.read_text() == "two"
    assert os.listdir(path.parent) == ["x.json"]  # no temporary file left behind


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    path = tmp_path / "x.bin"
    atomic_write_bytes(path, b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "not bytes")  # type: ignore[arg-type]
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["x.bin"]


def test_the_callers_temporary_name_is_used_and_must_be_new(tmp_path):
    path, tmp = tmp_path / "meta.json", tmp_path / ".tmp-host-123-meta.json"
    atomic_write_text(path, "{}", temp_path=tmp)
    assert path.read_text() == "{}" and not tmp.exists()
    tmp.write_text("someone else's")
    with pytest.raises(FileExistsError):
        atomic_write_text(path, "[]", temp_path=tmp)
    assert path.read_text() == "{}" and tmp.read_text() == "someone else's"  # neither touched


def test_commit_refuses_a_temporary_file_in_another_directory(tmp_path):
    (tmp_path / "other").mkdir()
    tmp = tmp_path / "other" / "x.tmp"
    tmp.write_text("data")
    with pytest.raises(ValueError, match="temp_path: expected a file in"):
        commit_temp_file(tmp, tmp_path / "x")
    assert tmp.exists() and not (tmp_path / "x").exists()


def test_files_get_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "x.md", "table")
    finally:
        os.umask(umask)
    assert (tmp_path / "x.md").stat().st_mode & 0o777 == 0o644  # readable by others, like open(..., "w")
