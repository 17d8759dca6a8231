"""Output folders checked before work starts, atomic writes, and input files named in errors."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from slungenv.files import atomic_write, check_out_dir, read_text


def test_out_dir_is_created_with_its_parents(tmp_path):
    out = check_out_dir(tmp_path / "a" / "b")
    assert out.is_dir() and list(out.iterdir()) == []  # the write probe leaves nothing


@pytest.mark.parametrize(
    "below, expect", [((), "is an existing file"), (("sub", "deeper"), "lies below the file")]
)
def test_out_dir_that_cannot_be_a_folder_is_named(tmp_path, below, expect):
    (tmp_path / "f").write_text("x")
    bad = tmp_path.joinpath("f", *below)
    with pytest.raises(ValueError, match=expect) as err:
        check_out_dir(bad, "--out")
    assert str(bad) in str(err.value) and "--out" in str(err.value)


def test_unwritable_out_dir_is_named():
    # Root writes through permission bits, so use a file system that refuses folders: /sys.
    bad = Path("/sys/slungenv-out-check")
    if not Path("/sys").is_dir() or os.access("/sys", os.W_OK) and _can_mkdir(bad):
        pytest.skip("no read-only file system to write into here")
    with pytest.raises(ValueError, match="cannot be written") as err:
        check_out_dir(bad)
    assert str(bad) in str(err.value)


def _can_mkdir(p: Path) -> bool:
    try:
        p.mkdir()
    except OSError:
        return False
    p.rmdir()
    return True


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path):
    path = tmp_path / "r.json"
    atomic_write(path, lambda fh: json.dump({"a": 1}, fh))
    assert json.loads(path.read_text()) == {"a": 1}

    def broken(fh):
        fh.write('{"a": 2, "b": ')
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        atomic_write(path, broken)
    assert json.loads(path.read_text()) == {"a": 1}  # the old file, untouched
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary left behind
    atomic_write(path, lambda fh: fh.write(b"\x00\x01"), mode="wb")
    assert path.read_bytes() == b"\x00\x01"


def test_atomic_write_honours_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write(tmp_path / "x", lambda fh: fh.write("x"))
    finally:
        os.umask(old)
    assert (tmp_path / "x").stat().st_mode & 0o777 == 0o640


def test_read_text_names_the_file_for_each_failure(tmp_path):
    latin = tmp_path / "w.json"
    latin.write_bytes('{"waypoints": "caf\xe9"}'.encode("latin-1"))
    cases = {
        tmp_path: "is a folder",
        tmp_path / "missing.json": "does not exist",
        latin: "is not UTF-8",
    }
    for path, expect in cases.items():
        with pytest.raises(ValueError, match=expect) as err:
            read_text(path, "--waypoints")
        assert str(path) in str(err.value) and "--waypoints" in str(err.value)
    ok = tmp_path / "ok.json"
    ok.write_text("héllo", encoding="utf-8")
    assert read_text(ok, "--waypoints") == "héllo"


def test_atomic_path_renames_on_success_only(tmp_path):
    from slungenv.files import atomic_path

    target = tmp_path / "v.mp4"
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".mp4" and tmp.parent == tmp_path and tmp != target
        tmp.write_bytes(b"one")
    assert target.read_bytes() == b"one"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("encoder died")
    assert target.read_bytes() == b"one"
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]
