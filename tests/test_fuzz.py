"""Mutated lines from the sample log: only the documented errors may escape the reader, never a traceback
of another type, and --skip-bad-lines always reads on."""

import gzip
import random

import pytest

from rbpf.errors import InputError, LogFormatError
from rbpf.logs import open_log
from rbpf.prepare import sample_log_path

N_CASES = 3000


def _sample_lines(n=60):
    with gzip.open(sample_log_path(), "rt") as f:
        return [next(f) for _ in range(n)]


def _mutate(line: str, rng: random.Random) -> str:
    tok = line.split()
    op = rng.randrange(10)
    if op == 0 and tok:                                     # truncate
        return " ".join(tok[:rng.randrange(len(tok))]) + "\n"
    if op == 1:                                             # extra fields
        return line.rstrip("\n") + " 1.0" * rng.randint(1, 3) + "\n"
    if op == 2 and len(tok) > 1:                            # non-numeric token
        tok[rng.randrange(1, len(tok))] = rng.choice(["x", "1.2.3", "--", "0x1f", "", "é"])
        return " ".join(tok) + "\n"
    if op == 3 and len(tok) > 1:                            # nan / inf anywhere
        tok[rng.randrange(1, len(tok))] = rng.choice(["nan", "inf", "-inf", "1e400"])
        return " ".join(tok) + "\n"
    if op == 4 and len(tok) > 1:                            # wrong beam count
        tok[1] = str(rng.choice([0, -3, 1, 999999, int(tok[1]) + 1 if tok[1].isdigit() else 7]))
        return " ".join(tok) + "\n"
    if op == 5:                                             # bytes that are not UTF-8
        b = bytearray(line.encode())
        b[rng.randrange(len(b))] = rng.choice([0xff, 0xc3, 0x80])
        return b.decode("latin-1")
    if op == 6:                                             # a random cut in the middle of a token
        k = rng.randrange(len(line))
        return line[:k] + "\n"
    if op == 7 and tok:                                     # unknown / mangled message type
        tok[0] = rng.choice(["FLASERX", "odom", "ROBOTLASER1", "RLASER", "PARAM", "#"])
        return " ".join(tok) + "\n"
    if op == 8 and len(tok) > 3:                            # swap two tokens
        i, j = rng.sample(range(len(tok)), 2)
        tok[i], tok[j] = tok[j], tok[i]
        return " ".join(tok) + "\n"
    return "\n" if rng.random() < 0.5 else "\t  \n"         # empty / blank


@pytest.mark.parametrize("block", range(6))
def test_fuzzed_logs_fail_only_with_documented_errors(tmp_path, block):
    rng = random.Random(1000 + block)
    lines = _sample_lines()
    cases = N_CASES // 6
    for case in range(cases):
        text = list(lines)
        touched = set()
        for _ in range(rng.randint(1, 3)):
            k = rng.randrange(len(text))
            text[k] = _mutate(text[k], rng)
            touched.add(k)
        intact = sum(1 for k, ln in enumerate(lines) if k not in touched and ln.startswith("FLASER"))
        p = tmp_path / f"c{case}.clf"
        p.write_bytes("".join(text).encode("latin-1", errors="replace") if any(ord(c) > 255 for c in "".join(text))
                      else "".join(text).encode("latin-1"))
        try:
            for s in open_log(p):
                assert s.ranges.shape == s.angles.shape
        except (LogFormatError, InputError) as e:
            msg = str(e)
            assert msg.startswith(str(p)) and "\n" not in msg
        # reading on: no LogFormatError escapes, and every intact laser line is read (a mutated line can
        # at most shadow one of them, by taking its timestamp)
        r = open_log(p, skip_bad_lines=True)
        try:
            n = sum(1 for _ in r)
        except InputError:
            n = 0                                   # no laser line left at all
        assert n >= intact - len(touched), (n, intact, dict(r.stats.skipped))


def test_truncated_gzip(tmp_path):
    data = gzip.compress(("".join(_sample_lines(400))).encode())
    p = tmp_path / "cut.clf.gz"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFormatError, match="cut short"):
        list(open_log(p))
    r = open_log(p, skip_bad_lines=True)          # reads what is there, then stops and says why
    n = sum(1 for _ in r)
    assert n > 0 and r.stats.skipped["gzip cut short"] == 1
