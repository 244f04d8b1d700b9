"""The progress bar: scans done of the total with the rate, silent when asked; the total counted from the log."""

from rbpf.logs import count_scans, open_log
from rbpf.prepare import sample_log_path
from rbpf.progress import Progress


def test_bar_shows_done_of_total(capsys):
    bar = Progress("run", True, total=10, every=0.0)
    for k in range(1, 8):
        bar.update(k, neff=3.25, updates=k)
    bar.close()
    err = capsys.readouterr().err
    assert "run" in err and "7/10" in err and "scan" in err and "neff=3.2" in err


def test_silent_bar_prints_nothing(capsys):
    bar = Progress("run", False, total=10)
    bar.update(5)
    bar.close()
    assert capsys.readouterr().err == ""


def test_count_scans_equals_what_the_reader_yields(tmp_path):
    log = sample_log_path()
    assert count_scans(log) == sum(1 for _ in open_log(log))
    assert count_scans(tmp_path / "missing.clf") is None


def test_count_scans_of_a_bag(tmp_path):
    from rbpf.cli import main

    assert main(["convert", "--to", "bag2", "--out", str(tmp_path / "b")]) == 0
    assert count_scans(tmp_path / "b") == sum(1 for _ in open_log(sample_log_path()))
