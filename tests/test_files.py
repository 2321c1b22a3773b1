"""Output files are replaced atomically: a failure leaves the old file, never half of a new one."""

import os
import stat

import pytest

from rig.errors import RunLogError
from rig.files import atomic_output, check_output_path, make_folder


def test_a_complete_write_replaces_the_file_with_the_umask_mode(tmp_path):
    out = tmp_path / "table.csv"
    with atomic_output(out, "the table") as f:
        f.write(b"a,b\n1,2\n")
    assert out.read_bytes() == b"a,b\n1,2\n"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0o600
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]  # no temporary left


def test_a_failing_write_leaves_the_old_file_and_no_temporary(tmp_path):
    out = tmp_path / "results.json"
    out.write_bytes(b"old")
    os.chmod(out, 0o640)
    with pytest.raises(ZeroDivisionError):
        with atomic_output(out, "the results") as f:
            f.write(b"half of the new")
            1 / 0
    assert out.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["results.json"]
    with atomic_output(out, "the results") as f:
        f.write(b"new")
    assert out.read_bytes() == b"new" and stat.S_IMODE(out.stat().st_mode) == 0o640  # mode kept


def test_os_errors_are_one_line_run_log_errors(tmp_path):
    (tmp_path / "figure.png").mkdir()
    with pytest.raises(RunLogError, match=r"figure\.png: cannot write the figure: a folder is in the way"):
        with atomic_output(tmp_path / "figure.png", "the figure") as f:
            f.write(b"png")
    with pytest.raises(RunLogError, match="cannot write the figure"):
        with atomic_output(tmp_path / "missing" / "figure.png", "the figure") as f:
            f.write(b"png")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(RunLogError, match=r"afile: cannot create the output folder: a file is in the way"):
        make_folder(tmp_path / "afile", "the output folder")
    assert make_folder(tmp_path / "a" / "b", "the output folder").is_dir()


def test_outputs_go_only_onto_a_regular_file_or_a_new_path(tmp_path):
    fifo = tmp_path / "sweep.csv"
    os.mkfifo(fifo)
    for overwrite in (True, False):  # the sweep's outputs (overwrite) and export/recover's (no --force)
        with pytest.raises(RunLogError, match=r"sweep\.csv: is a FIFO, not a regular file; the sweep table is "
                                              r"written only to a regular file or a new path"):
            with atomic_output(fifo, "the sweep table", overwrite=overwrite) as f:
                f.write(b"x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)  # not replaced by a regular file
    assert [p.name for p in tmp_path.iterdir()] == ["sweep.csv"]  # no temporary left
    assert check_output_path(tmp_path / "new.csv", "the table", overwrite=False) == tmp_path / "new.csv"
    old = tmp_path / "old.csv"
    old.write_bytes(b"old")
    assert check_output_path(old, "the table") == old
    with pytest.raises(RunLogError, match=r"old\.csv: exists; the table does not overwrite it without --force"):
        with atomic_output(old, "the table", overwrite=False) as f:
            f.write(b"new")
    assert old.read_bytes() == b"old"


def test_a_file_appearing_during_the_write_is_not_replaced_without_overwrite(tmp_path):
    out = tmp_path / "late.csv"
    with pytest.raises(RunLogError, match="exists; the table does not overwrite it"):
        with atomic_output(out, "the table", overwrite=False) as f:
            f.write(b"new")
            out.write_bytes(b"written by someone else meanwhile")
    assert out.read_bytes() == b"written by someone else meanwhile"
    assert [p.name for p in tmp_path.iterdir()] == ["late.csv"]
