"""Fuzzing ``iter_carmen`` with hypothesis: random and mutated lines, damaged gzip streams.

Properties (fixed derandomized seed so the run is reproducible; ~300 examples, a few seconds):

* strict mode raises nothing but :class:`DataFormatError` (and no other warning than
  :class:`DataFormatWarning`);
* with ``skip_bad_lines=True`` it raises nothing for line-level damage, every line is counted in
  exactly one category, and the first skipped line is the line strict mode fails on;
* a damaged gzip stream gives a ``DataFormatError`` after a prefix of the records of the intact file.
"""

from __future__ import annotations

import gzip
import warnings

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pfslam.datasets.carmen import ReadStats, iter_carmen
from pfslam.datasets.errors import DataFormatError, DataFormatWarning

SETTINGS = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

NUM = st.one_of(
    st.floats(-100, 100).map(repr),
    st.floats(0.01, 80).map(lambda v: f"{v:.2f}"),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 400).map(str),
    st.sampled_from(["0", "-0", "1e3", "nan", "inf", "-inf", "81.83", "1_0", ".5", "+2"]),
)
WORD = st.one_of(NUM, st.text(alphabet="abcXYZ019.-+_e#\t\x00\xe9\u2003", min_size=0, max_size=6))


@st.composite
def valid_line(draw):
    kind = draw(
        st.sampled_from(
            ["FLASER", "RLASER", "ROBOTLASER1", "ROBOTLASER2", "RAWLASER1", "RAWLASER2"]
            + ["ODOM", "PARAM", "NEFF", "REMISSIONFLASER", "#"]
        )
    )
    n = draw(st.integers(0, 12))
    r = [draw(NUM) for _ in range(n)]
    pose = [draw(NUM) for _ in range(6)]
    t = draw(NUM)
    if kind in ("FLASER", "RLASER"):
        f = [kind, str(n), *r, *pose, t, "host", t]
    elif kind in ("ROBOTLASER1", "ROBOTLASER2"):
        m = draw(st.integers(0, 3))
        f = [kind, "0", draw(NUM), "3.14", draw(NUM), draw(NUM), "0.01", "0", str(n), *r, str(m)]
        f += [draw(NUM) for _ in range(m)] + pose + ["0"] * 5 + [t, "h", t]
    elif kind in ("RAWLASER1", "RAWLASER2"):
        f = [kind, "0", draw(NUM), "3.14", draw(NUM), draw(NUM), "0.01", "0", str(n), *r, "0", t, "h", t]
    elif kind == "ODOM":
        f = [kind, *pose[:3], draw(NUM), draw(NUM), "0", t, "h", t]
    elif kind == "PARAM":
        name = draw(
            st.sampled_from(
                ["robot_frontlaser_offset", "robot_rearlaser_angular_offset", "robot_front_laser_max"]
                + ["robot_rear_laser_max", "x"]
            )
        )
        f = [kind, name, draw(NUM), "0", "h", "0"]
    else:
        f = [kind, *r]
    return f


@st.composite
def mutated_line(draw):
    f = draw(valid_line())
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.sampled_from(["delete", "insert", "replace", "swap"]))
        if op == "delete" and f:
            del f[draw(st.integers(0, len(f) - 1))]
        elif op == "insert":
            f.insert(draw(st.integers(0, len(f))), draw(WORD))
        elif op == "replace" and f:
            f[draw(st.integers(0, len(f) - 1))] = draw(WORD)
        elif op == "swap" and len(f) > 1:
            i, j = draw(st.integers(0, len(f) - 1)), draw(st.integers(0, len(f) - 1))
            f[i], f[j] = f[j], f[i]
    sep = draw(st.sampled_from([" ", "  ", "\t"]))
    text = sep.join(f)
    if draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]
    return text


VALID_TEXT = valid_line().map(" ".join)
LINES = st.lists(
    st.one_of(VALID_TEXT, VALID_TEXT, VALID_TEXT, mutated_line(), mutated_line(), st.text(max_size=40)),
    min_size=1,
    max_size=12,
)


def _strict(path):
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy RuntimeWarnings etc. would be bugs
        warnings.simplefilter("ignore", DataFormatWarning)
        try:
            for r in iter_carmen(path):
                out.append(r)
        except DataFormatError as exc:
            return out, exc
    return out, None


@SETTINGS
@given(lines=LINES)
def test_random_and_mutated_lines(tmp_path_factory, lines):
    p = tmp_path_factory.mktemp("fuzz") / "f.clf"
    p.write_bytes("\n".join(lines).encode("utf-8", errors="surrogatepass"))
    got, exc = _strict(p)

    stats = ReadStats()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.simplefilter("ignore", DataFormatWarning)
        recs = list(iter_carmen(p, skip_bad_lines=True, stats=stats))
    assert len(recs) == stats.scans + stats.odometry
    records = stats.scans + stats.odometry + stats.params + stats.comments + stats.unknown
    skipped = stats.bad_lines + stats.scans_without_pose + sum(stats.duplicate_scans.values())
    assert stats.lines == records + skipped
    if exc is None:
        assert stats.bad_lines == 0 and len(recs) == len(got)
    else:
        assert exc.line == stats.bad_line_numbers[0]
        assert str(exc).startswith(f"{p}:{exc.line}: expected ")
        assert len(got) <= len(recs)
    for r in recs:
        if hasattr(r, "ranges"):
            assert (r.ranges >= 0).all() and r.ranges.shape == r.angles.shape
            assert r.max_range > 0


@SETTINGS
@given(
    lines=st.lists(valid_line(), min_size=5, max_size=40),
    cut=st.floats(0, 1),
    flips=st.integers(0, 4),
    data=st.data(),
)
def test_damaged_gzip(tmp_path_factory, lines, cut, flips, data):
    text = ("\n".join(" ".join(f) for f in lines) + "\n").encode()
    d = tmp_path_factory.mktemp("gz")
    intact = d / "ok.clf"
    intact.write_bytes(text)
    full, _ = _strict(intact)
    blob = bytearray(gzip.compress(text))
    blob = blob[: max(2, int(len(blob) * cut))]
    for _ in range(flips):
        i = data.draw(st.integers(10, max(10, len(blob) - 1)))
        if i < len(blob):
            blob[i] ^= data.draw(st.integers(1, 255))
    p = d / "bad.clf.gz"
    p.write_bytes(bytes(blob))
    got, exc = _strict(p)  # anything but DataFormatError would propagate and fail here
    if flips == 0 and exc is not None and "gzip" in exc.expected:
        # truncation only: what came out is a prefix of the intact file's records
        assert len(got) <= len(full)
        assert [r.line for r in got] == [r.line for r in full[: len(got)]]
    stats = ReadStats()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataFormatWarning)
        list(iter_carmen(p, skip_bad_lines=True, stats=stats))  # never raises
    if exc is not None and "gzip" in exc.expected:
        assert stats.truncated
