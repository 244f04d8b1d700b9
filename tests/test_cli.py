import os
import subprocess
import sys

import pytest

from rbpf.cli import main


def test_help_lists_commands():
    out = subprocess.run([sys.executable, "-m", "rbpf", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for c in ("run", "map", "eval", "simulate"):
        assert c in out.stdout


def test_help_does_not_import_numba():
    code = "import sys; from rbpf.cli import build_parser; build_parser(); print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "False"


def test_bad_line_is_one_line_exit_2(tmp_path, capsys):
    p = tmp_path / "bad.clf"
    p.write_text("FLASER 3 1 1\n")
    assert main(["map", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{p}:1:" in err[0] and "Traceback" not in err[0]


def test_unknown_config_key(tmp_path, capsys):
    c = tmp_path / "c.toml"
    c.write_text("lstepp = 0.1\n")
    assert main(["run", "--out", str(tmp_path / "o"), "--config", str(c)]) == 2
    assert "unknown key 'lstepp'; did you mean 'lstep'?" in capsys.readouterr().err


def test_bad_option_value(tmp_path, capsys):
    assert main(["map", "--out", str(tmp_path / "o"), "--delta", "abc"]) == 2
    assert "delta" in capsys.readouterr().err


def test_missing_log(tmp_path, capsys):
    assert main(["map", str(tmp_path / "none.clf"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_unwritable_output_folder(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    assert main(["map", "--out", str(f / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot create the output folder" in err[0]


def test_resume_without_checkpoint(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path)]) == 2
    assert "no checkpoint to resume from" in capsys.readouterr().err


def test_unreadable_log(tmp_path, capsys, monkeypatch):
    # (as root no file is unreadable, so the permission error is raised where the reader opens the file)
    import rbpf.logs.carmen as carmen

    log = tmp_path / "locked.clf"
    log.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\n")

    def denied(path, mode="r", *a, **k):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(carmen, "open", denied, raising=False)
    assert main(["run", str(log), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rbpf run: error: {log}: cannot open: Permission denied"]


def test_outputs_follow_the_umask(tmp_path):
    import os
    import stat

    from rbpf.outputs import write_text

    old = os.umask(0o022)
    try:
        write_text(tmp_path / "a.txt", "x")
        os.umask(0o077)
        write_text(tmp_path / "b.txt", "y")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o644
    assert stat.S_IMODE(os.stat(tmp_path / "b.txt").st_mode) == 0o600


def test_a_run_failing_on_line_one_leaves_no_folder(tmp_path):
    bad = tmp_path / "bad.clf"
    bad.write_text("FLASER 3 1.0 oops 1.0 0 0 0 0 0 0 1.0 host 1.0\n")
    out = tmp_path / "out"
    assert main(["run", str(bad), "--out", str(out)]) == 2
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    assert main(["run", str(bad), "--out", str(kept)]) == 2
    assert kept.is_dir()                 # a folder the user made stays


def test_a_mistyped_option_names_the_nearest(capsys):
    assert main(["run", "--partcles", "3"]) == 2
    err = capsys.readouterr().err
    assert "--partcles" in err and "did you mean --particles?" in err
    assert main(["map", "--out", "x", "--detla", "0.1"]) == 2
    assert "did you mean --delta?" in capsys.readouterr().err


def test_run_help_gives_every_parameter_a_meaning_and_default():
    import dataclasses

    from rbpf.config import Config

    out = subprocess.run([sys.executable, "-m", "rbpf", "run", "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "400"}).stdout
    lines = out.splitlines()
    for f in dataclasses.fields(Config):
        k = next((i for i, ln in enumerate(lines) if ln.strip().startswith(f"--{f.name} ")), None)
        assert k is not None, f.name
        text = lines[k]
        for ln in lines[k + 1:]:
            if not ln.strip() or ln.strip().startswith("--"):
                break
            text += " " + ln.strip()
        assert f.metadata["help"][:20] in text and text.rstrip().endswith("]"), text
    assert "motion parameters:" in out and "scan matching parameters:" in out
    # rbpf map shows only the parameters it uses, and still takes the others
    out = subprocess.run([sys.executable, "-m", "rbpf", "map", "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "400"}).stdout
    assert "--delta" in out and "--particles" not in out and "--srr" not in out


def test_the_configuration_stays_small_and_reads_old_loop_closure_switches():
    """At most 35 keys; loopClosure is one choice, and the true / false of configurations written before it
    was one still read as 'online' / 'off'."""
    import dataclasses

    from rbpf.config import Config
    from rbpf.errors import ConfigError

    assert len(dataclasses.fields(Config)) <= 35
    assert Config.from_dict({"loopClosure": "true"}).loopClosure == "online"
    assert Config.from_dict({"loopClosure": False}).closes_loops is False
    end = Config.from_dict({"loopClosure": "end"})
    assert end.closes_loops and not end.closes_loops_online
    with pytest.raises(ConfigError, match="loopClosure"):
        Config.from_dict({"loopClosure": "sometimes"})


def test_quiet_prints_nothing_but_warnings(tmp_path, capsys):
    """--quiet: no final line, no notes (the ranges chosen), no progress; a warning (lines skipped) still shows."""
    assert main(["simulate", "--out", str(tmp_path / "sim"), "--loops", "1", "--quiet"]) == 0
    log = tmp_path / "sim" / "sim.clf"
    assert capsys.readouterr() == ("", "")
    assert main(["map", str(log), "--out", str(tmp_path / "loud")]) == 0
    loud = capsys.readouterr()
    assert loud.out.startswith("map: ") and "ranges: " in loud.err
    assert main(["map", str(log), "--out", str(tmp_path / "m"), "-q"]) == 0
    assert capsys.readouterr() == ("", "")
    lines = log.read_text().splitlines(keepends=True)
    bad = tmp_path / "bad.clf"
    bad.write_text("".join(lines[:5]) + "FLASER 3 1.0 oops\n" + "".join(lines[5:]))
    assert main(["map", str(bad), "--out", str(tmp_path / "b"), "--quiet", "--skip-bad-lines"]) == 0
    got = capsys.readouterr()
    assert got.out == "" and got.err.startswith("warning: 1 lines skipped")
    assert (tmp_path / "m" / "map.pgm").exists()
