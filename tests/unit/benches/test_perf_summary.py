"""``bench profile --perf``'s summary of ``perf script`` lines, against counts made by hand."""

import pytest

from activesense.launch_scripts.benches import profile

PY = "/root/.pyenv/versions/3.11.7/lib/libpython3.11.so.1.0"
ZENOH = "/venv/lib/python3.11/site-packages/zenoh/zenoh.abi3.so"
NUMPY = "/venv/lib/python3.11/site-packages/numpy/_core/_multiarray_umath.cpython-311.so"


@pytest.mark.parametrize(
    ("dso", "library"),
    [
        ("[kernel.kallsyms]", "kernel"),
        ("[vdso]", "kernel"),
        (PY, "python"),
        ("/usr/bin/python3.11", "python"),
        (ZENOH, "zenoh"),
        (NUMPY, "numpy"),
        ("/venv/lib/python3.11/site-packages/scipy.libs/libscipy_openblas-68440149.so", "lapack"),
        ("/venv/lib/python3.11/site-packages/msgspec/_core.cpython-311.so", "msgspec"),
        ("[unknown]", "numba"),
        ("/usr/lib/x86_64-linux-gnu/libc.so.6", "libc"),
        ("/venv/lib/python3.11/site-packages/lz4/frame/_frame.cpython-311.so", "compression"),
        ("/usr/lib/x86_64-linux-gnu/libcrypto.so.3", "other"),
    ],
)
def test_each_shared_object_falls_in_its_library(dso, library):
    assert profile.library_of(dso) == library


def _line(pid, tid, dso):
    return f"{pid:>6}/{tid:<6}  7fe5bd04385c ({dso})"


def test_samples_are_split_by_kind_thread_and_library_as_counted():
    # robot 101 (main thread 101, a Zenoh thread 105), fusion 200, a stranger 300, idle 0
    lines = (
        [_line(101, 101, PY)] * 6
        + [_line(101, 101, NUMPY)] * 2
        + [_line(101, 105, ZENOH)] * 3
        + [_line(101, 105, "[kernel.kallsyms]")] * 1
        + [_line(200, 200, PY)] * 4
        + [_line(300, 300, PY)] * 5
        + ["     0/0      ffffffff823e390b ([kernel.kallsyms])"] * 7
        + ["", "not a sample", "x/y 1 (a)"]  # not perf's: left out
    )
    res = profile.summarize_perf(lines, {101: "robot", 200: "fusion"}, seconds=2.0, rate=100)
    assert res["samples"] == 28
    robot = res["kinds"]["robot"]
    assert robot["samples"] == 12
    ms = 1e3 / 100 / 2.0  # one sample: 5 ms of CPU per s of sampling
    assert robot["cpu_ms_per_s"] == pytest.approx(12 * ms)
    assert robot["main"]["cpu_ms_per_s"] == pytest.approx(8 * ms)
    assert robot["other"]["cpu_ms_per_s"] == pytest.approx(4 * ms)
    assert robot["main"]["share"] == pytest.approx({"python": 6 / 8, "numpy": 2 / 8})
    assert robot["other"]["share"] == pytest.approx({"zenoh": 3 / 4, "kernel": 1 / 4})
    assert res["kinds"]["fusion"]["main"]["share"] == {"python": 1.0}
    assert res["kinds"]["other"]["samples"] == 5
    assert res["kinds"]["idle"]["samples"] == 7
    for r in res["kinds"].values():  # a thread's shares add up to all of its samples
        for t in ("main", "other"):
            if r[t]["cpu_ms_per_s"]:
                assert sum(r[t]["share"].values()) == pytest.approx(1.0)
            else:
                assert r[t]["share"] == {}
