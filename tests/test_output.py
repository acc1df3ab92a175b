"""All files of a run or none; OSErrors named; output folders that stay inside OUT (issue 10)."""

import os

import pytest

from ajcli import output
from ajcli.output import _umask
from ajcli.output import OutputError, output_folder, output_folders, write_folder_atomic


def files(folder):
    return sorted(p.name for p in folder.iterdir())


def test_writes_every_file(tmp_path):
    written = write_folder_atomic(tmp_path / "a" / "b", {"x.json": "{}\n", "y.pdf": b"%PDF"})
    assert [p.name for p in written] == ["x.json", "y.pdf"]
    assert (tmp_path / "a" / "b" / "y.pdf").read_bytes() == b"%PDF"
    assert files(tmp_path / "a" / "b") == ["x.json", "y.pdf"]


def test_replaces_previous_files_and_keeps_others(tmp_path):
    write_folder_atomic(tmp_path, {"x.json": "old", "keep.txt": "mine"})
    write_folder_atomic(tmp_path, {"x.json": "new"})
    assert (tmp_path / "x.json").read_text() == "new"
    assert files(tmp_path) == ["keep.txt", "x.json"]


def _fail_on_rename(monkeypatch, number, error):
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == number:
            raise error
        return real(src, dst)
    monkeypatch.setattr(output.os, "replace", replace)


@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_a_failure_in_the_rename_phase_puts_the_previous_files_back(tmp_path, monkeypatch, error):
    write_folder_atomic(tmp_path, {"results.json": "old json", "report.html": "old html"})
    _fail_on_rename(monkeypatch, 3, error)       # backup json, place json, backup html -> fails
    with pytest.raises(type(error)):
        write_folder_atomic(tmp_path, {"results.json": "new json", "report.html": "new html"})
    monkeypatch.undo()
    assert (tmp_path / "results.json").read_text() == "old json"
    assert (tmp_path / "report.html").read_text() == "old html"
    assert files(tmp_path) == ["report.html", "results.json"]        # no temporary file left
    assert (tmp_path / "report.html").stat().st_mode & 0o777 == 0o666 & ~_umask()


def test_a_full_disk_while_writing_leaves_nothing(tmp_path, monkeypatch):
    class Full:
        def __len__(self):
            return 1
    target = tmp_path / "out" / "stem"
    with pytest.raises(TypeError):                 # any failure while writing: nothing stays, not even the folder
        write_folder_atomic(target, {"results.json": "{}", "report.pdf": Full()})
    assert not (tmp_path / "out").exists()


def test_os_errors_name_the_path(tmp_path):
    (tmp_path / "stem").write_text("a file where the folder belongs")
    with pytest.raises(NotADirectoryError) as info:
        write_folder_atomic(tmp_path / "stem", {"results.json": "{}"})
    assert "stem" in str(info.value.filename)
    assert files(tmp_path) == ["stem"]


@pytest.mark.parametrize("name", ["...toml", "..toml", "/x/...toml"])
def test_stems_that_would_leave_out_are_refused(tmp_path, name):
    with pytest.raises(OutputError, match="no usable folder"):
        output_folder(tmp_path, name)


def test_two_inputs_with_one_stem_are_refused(tmp_path):
    with pytest.raises(OutputError, match=r"a/car.toml and b/car.toml would both write"):
        output_folders(tmp_path, ["a/car.toml", "b/car.toml"])
    assert [p.name for p in output_folders(tmp_path, ["a/car.toml", "b/van.toml"])] == ["car", "van"]


def test_a_staged_file_is_placed_with_the_other_files(tmp_path):
    target = tmp_path / "a" / "out"
    with output.staged_file(target, "rows.csv") as handle:
        handle.write("x\n1\n")
        handle.close()
        write_folder_atomic(target, {"rows.json": "{}", "rows.csv": output.Path(handle.name)})
    assert files(target) == ["rows.csv", "rows.json"]
    assert (target / "rows.csv").read_text() == "x\n1\n"
    assert (target / "rows.csv").stat().st_mode & 0o777 == 0o666 & ~_umask()
    assert files(tmp_path / "a") == ["out"]                        # no temporary file left beside it


@pytest.mark.parametrize("error", [KeyboardInterrupt(), OSError(28, "No space left on device")])
def test_a_staged_file_not_placed_leaves_nothing(tmp_path, error):
    with pytest.raises(type(error)):
        with output.staged_file(tmp_path / "a" / "b" / "out", "rows.csv") as handle:
            handle.write("x\n")
            raise error
    assert files(tmp_path) == []                                   # neither the file nor the folders made for it
    (tmp_path / "mine").mkdir()
    with pytest.raises(type(error)):
        with output.staged_file(tmp_path / "mine" / "out", "rows.csv"):
            raise error
    assert files(tmp_path) == ["mine"] and files(tmp_path / "mine") == []   # a folder that was there stays
