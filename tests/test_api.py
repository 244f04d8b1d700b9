"""The Python interface: the README's example runs as written, and what it returns is what the CLI writes."""

import os
import re

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _readme_example() -> str:
    with open(os.path.join(ROOT, "README.md")) as f:
        text = f.read()
    m = re.search(r"## Python\n.*?```python\n(.*?)```", text, re.S)
    assert m, "README.md has a '## Python' section with a ```python example"
    return m.group(1)


def test_readme_example_runs_as_written(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    scope = {}
    exec(compile(_readme_example(), "README.md", "exec"), scope)
    result = scope["result"]
    n = len(result.stamps)
    assert result.trajectory.shape == (n, 3) and n > 1000
    assert result.map.ndim == 2 and result.resolution == 0.05 and result.out is None
    err = scope["rbpf"].evaluate(result, os.path.join(ROOT, "rbpf", "data", "sample.relations"))
    assert err["coverage"] > 0.99 and err["trans_mean"] < 0.1
    assert capsys.readouterr().out.strip()        # the example prints what it computed


def test_run_returns_what_the_cli_writes(tmp_path):
    import rbpf
    from rbpf.outputs import read_trajectory

    result = rbpf.run(None, tmp_path / "out", particles=4, loopClosure=False, refineScans=False)
    stamps, poses = read_trajectory(tmp_path / "out" / "trajectory.txt")
    assert result.stamps == list(stamps)
    np.testing.assert_array_equal(result.trajectory, poses)
    np.testing.assert_array_equal(result.map, np.load(tmp_path / "out" / "map.npy"))
    assert result.metrics["particles"] == 4 and result.out == os.fspath(tmp_path / "out")


def test_unknown_parameter_names_the_nearest():
    import pytest

    import rbpf
    from rbpf.errors import ConfigError

    with pytest.raises(ConfigError, match="did you mean 'particles'"):
        rbpf.run(particle=4)


def test_open_log_yields_the_sample_scans():
    import rbpf

    scans = rbpf.open_log()
    first = next(iter(scans))
    assert first.ranges.shape == first.angles.shape and first.odom.shape == (3,)
