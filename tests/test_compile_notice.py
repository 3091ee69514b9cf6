"""The launcher's compile step: silent on a warm cache, a line per kernel module when one takes
long (a cold cache), nothing with quiet. The cold case is forced by a zero notice threshold
(compiling for real is tests/unit/formation's cache-key test)."""

from __future__ import annotations

import io

from activesense.launch_scripts import launcher


def test_warm_cache_prints_nothing():
    launcher.compile_kernels(quiet=True)  # whatever the cache held, it is warm now
    out = io.StringIO()
    done = launcher.compile_kernels(stream=out)
    assert [name for name, _, _ in done] == ["tracking", "formation", "cl"]
    assert not any(cold for _, _, cold in done)
    assert out.getvalue() == ""


def test_a_slow_module_is_named_with_its_place(monkeypatch):
    monkeypatch.setattr(launcher, "COMPILE_NOTICE_S", 0.0)
    import activesense._compile as comp

    real = comp.ensure_compiled

    def slow(progress):  # each module takes longer than the threshold
        import time

        def wrapped(name, i, n):
            progress(name, i, n)
            time.sleep(0.05)

        return real(wrapped)

    monkeypatch.setattr(comp, "ensure_compiled", slow)
    out = io.StringIO()
    launcher.compile_kernels(stream=out)
    lines = out.getvalue().splitlines()
    assert "compiling the numba kernels" in lines[0]
    assert [ln.split("]")[0].split("[")[1] for ln in lines[1:4]] == ["1/3", "2/3", "3/3"]
    assert lines[1].endswith("tracking ...") and lines[3].endswith("cl ...")
    assert lines[-1] == "activesense: kernels compiled (loaded)"

    quiet = io.StringIO()
    launcher.compile_kernels(quiet=True, stream=quiet)
    assert quiet.getvalue() == ""
