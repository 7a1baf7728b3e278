"""Bad input to python -m tuning.identify and python -m tuning.export: one line naming the file, the field and
what was expected, a non-zero exit, and nothing written or changed (every file compared byte for byte before and
after).  What used to escape: an output folder of another tool overwritten, the input overwritten by its own
export, tracebacks for damaged archives and unusable output paths, gains exported unchecked."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from tests.test_export import _result
from tuning import export, identify

PLANAR = os.path.join(os.path.dirname(__file__), "data", "planar_two_link.urdf")
GAINS = {"kp": [2400.0, 1900.0], "kv": [95.0, 80.0], "ki": [800.0, 1200.0]}


def _snapshot(folder) -> dict:
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _refused(tool, argv, folder, capsys, *needles):
    """``tool.main(argv)`` exits 2 with one error line holding every needle, and leaves ``folder`` as it was."""
    before = _snapshot(folder)
    capsys.readouterr()
    assert tool.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ": error: " in err[0], err
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    assert _snapshot(folder) == before
    return err[0]


def _result_file(tmp_path, gains=GAINS, name="result.json"):
    result, _ = _result("classical_pid", gains)
    path = tmp_path / name
    path.write_text(json.dumps(result, default=str).replace("Infinity", '"inf"'))
    return path


def _log(tmp_path):
    t = np.arange(200) * 1e-3
    cols = {"t": t, "shoulder.position": 0.1 * np.sin(t), "shoulder.effort": np.cos(t),
            "elbow.position": 0.1 * np.cos(t), "elbow.effort": np.sin(t)}
    path = tmp_path / "log.csv"
    path.write_text(",".join(cols) + "\n" + "\n".join(",".join(repr(float(c[i])) for c in cols.values())
                                                       for i in range(len(t))) + "\n")
    return path


def test_identify_refuses_a_folder_holding_a_tuning_run(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "result.json").write_text('{"tuned": {}}\n')
    (run / "config.toml").write_text('arm = "book"\n')
    log = _log(tmp_path)
    _refused(identify, [str(log), "--arm", PLANAR, "--out", str(run), "--quiet"], tmp_path, capsys,
             repr(str(run)), "python -m tuning.optimize", "result.json", "--force")
    _refused(identify, ["--design", "--arm", PLANAR, "--out", str(run), "--quiet"], tmp_path, capsys,
             "python -m tuning.optimize", "--force")


def test_the_tuner_refuses_a_folder_holding_an_identification(tmp_path, capsys):
    from tuning import optimize

    folder = tmp_path / "id"
    folder.mkdir()
    (folder / "identified.json").write_text("{}\n")
    (folder / "config.toml").write_text('arm = "identified.urdf"\n')
    _refused(optimize, ["--out", str(folder), "--iterations", "1", "--quiet"], tmp_path, capsys,
             "python -m tuning.identify", "identified.json", "--force")
    # asked to (--force), it writes there: its own files beside the identification's record
    assert optimize.main(["--out", str(folder), "--iterations", "1", "--starts", "1", "--explore", "off",
                          "--duration", "0.2", "--scenario-set", "nominal", "--force", "--quiet"]) in (0, None)
    assert (folder / "result.json").exists() and (folder / "identified.json").read_text() == "{}\n"


@pytest.mark.parametrize("content, needle", [(b"", "EOFError"), (b"PK\x03\x04 truncated", "BadZipFile")])
def test_a_damaged_npz_log_is_refused_in_one_line(content, needle, tmp_path, capsys):
    log = tmp_path / "log.npz"
    log.write_bytes(content)
    _refused(identify, [str(log), "--arm", PLANAR, "--out", str(tmp_path / "out"), "--quiet"], tmp_path, capsys,
             str(log), "not a readable .npz archive", needle)


def test_a_semicolon_csv_is_refused_saying_what_its_delimiter_was(tmp_path, capsys):
    log = tmp_path / "log.csv"
    log.write_text("t;shoulder.position;shoulder.effort\n0,0;0,1;0,5\n")
    _refused(identify, [str(log), "--arm", PLANAR, "--out", str(tmp_path / "out"), "--quiet"], tmp_path, capsys,
             str(log), "semicolons", "comma-separated")


@pytest.mark.parametrize("gains, field", [
    ({**GAINS, "kp": [float("nan"), 1900.0]}, "tuned.gains.kp[0] must be a finite number"),
    ({**GAINS, "kv": [95.0, -1.0]}, "tuned.gains.kv[1] must be >= 0"),
    ({**GAINS, "kp": [0.0, 1900.0]}, "tuned.gains.kp[0] must be > 0"),
    ({**GAINS, "ki": [800.0, 1200.0, 5.0]}, "tuned.gains.ki has 3 values for an arm of 2 joints"),
    ({**GAINS, "kv": ["95", 80.0]}, "tuned.gains.kv[0] must be a finite number (got '95')"),
    ({"kv": [95.0, 80.0]}, "tuned.gains.kp is missing"),
])
def test_gains_are_checked_before_export(gains, field, tmp_path, capsys):
    src = _result_file(tmp_path, gains)
    _refused(export, [str(src), "--format", "ros2_control", "--out", str(tmp_path / "gains.yaml")], tmp_path, capsys,
             f"result {str(src)!r}", field)


def test_export_output_paths_that_would_lose_data_or_cannot_be_written(tmp_path, capsys):
    src = _result_file(tmp_path)
    fmt = ["--format", "ros2_control"]
    _refused(export, [str(src), *fmt, "--out", str(src)], tmp_path, capsys, "is the input")
    (tmp_path / "folder").mkdir()
    _refused(export, [str(src), *fmt, "--out", str(tmp_path / "folder")], tmp_path, capsys, "is a folder")
    (tmp_path / "afile").write_text("x")
    _refused(export, [str(src), *fmt, "--out", str(tmp_path / "afile" / "a.yaml")], tmp_path, capsys,
             "which is a file")
    mine = tmp_path / "notes.yaml"
    mine.write_text("notes: the user's own file\n")
    _refused(export, [str(src), *fmt, "--out", str(mine)], tmp_path, capsys, "not this tool's earlier output",
             "--force")
    # an earlier export is replaced; another file only when asked
    out = tmp_path / "gains.yaml"
    assert export.main([str(src), *fmt, "--out", str(out)]) == 0
    first = out.read_bytes()
    gains2 = {**GAINS, "kp": [2000.0, 1500.0]}
    assert export.main([str(_result_file(tmp_path, gains2, "r2.json")), *fmt, "--out", str(out)]) == 0
    assert out.read_bytes() != first and b"jaxarm export of r2.json" in out.read_bytes()
    assert export.main([str(src), *fmt, "--out", str(mine), "--force"]) == 0
    assert b"jaxarm export of" in mine.read_bytes()
    assert not list(tmp_path.glob(".tmp-*"))


def test_a_toml_table_of_an_unknown_name_gets_its_error_and_no_warning_of_keys_outside_a_section(tmp_path, capsys):
    from tuning import optimize

    cfg = tmp_path / "c.toml"
    cfg.write_text("[tune]\niterations = 3\n")
    _refused(optimize, ["--config", str(cfg), "--out", str(tmp_path / "out")], tmp_path, capsys, "'tune'")


def test_a_folder_that_refuses_writes_is_named_before_anything_is_computed(tmp_path, capsys, monkeypatch):
    """An output folder the filesystem will not write to: export's file and identification's folder are refused in
    one line naming the folder and the reason, before any work, and nothing is written.  The check makes a file
    there, as the write will, so it holds for root too (whom a permission bit does not stop, a read-only
    filesystem does); as root, the filesystem's refusal is that file's creation failing with EROFS."""
    import errno
    import tempfile

    from tuning import io as tio

    src = _result_file(tmp_path)
    log = _log(tmp_path)
    locked = tmp_path / "locked"
    locked.mkdir()
    if os.geteuid() == 0:
        real = tempfile.mkstemp

        def refuse(*args, dir=None, **kwargs):
            if dir is not None and os.path.realpath(dir).startswith(os.path.realpath(locked)):
                raise OSError(errno.EROFS, os.strerror(errno.EROFS), dir)
            return real(*args, dir=dir, **kwargs)

        monkeypatch.setattr(tio.tempfile, "mkstemp", refuse)
        reason = os.strerror(errno.EROFS)
    else:
        locked.chmod(0o555)
        reason = "Permission denied"
    try:
        _refused(export, [str(src), "--format", "ros2_control", "--out", str(locked / "gains.yaml")], tmp_path,
                 capsys, f"cannot write to folder {str(locked)!r}", reason)
        _refused(identify, [str(log), "--arm", PLANAR, "--out", str(locked / "id"), "--quiet"], tmp_path, capsys,
                 "cannot write to folder", reason)
        _refused(identify, [str(log), "--arm", PLANAR, "--out", str(locked), "--quiet"], tmp_path, capsys,
                 f"cannot write to folder {str(locked)!r}", reason)
    finally:
        locked.chmod(0o755)
    assert list(locked.iterdir()) == []
