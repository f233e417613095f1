"""runs.progress.Progress: plain lines when stderr is not a terminal (CI, logs, pipes)."""
import io

from gearrattle.runs.progress import Progress


def test_plain_lines_count_work_and_failures():
    out = io.StringIO()
    with Progress(3, "sweep", stream=out, every=0.0) as bar:
        bar.update()
        bar.update(failed=1)
        bar.update(failed=1)
    lines = out.getvalue().splitlines()
    assert lines[0] == "gearrattle: sweep: 0/3 cases"
    assert lines[1].startswith("gearrattle: sweep: 1/3 cases, ") and "s left" in lines[1]
    assert lines[2].startswith("gearrattle: sweep: 2/3 cases, 1 failed, ")
    assert lines[-1].startswith("gearrattle: sweep: 3/3 cases, 1 failed, ") and "left" not in lines[-1]


def test_lines_are_rate_limited_and_disabled_is_silent():
    out = io.StringIO()
    with Progress(100, "ensemble", unit="run", stream=out, every=3600.0) as bar:
        for _ in range(100):
            bar.update()
    assert out.getvalue().splitlines() == ["gearrattle: ensemble: 0/100 runs",
                                           out.getvalue().splitlines()[-1]]
    assert out.getvalue().splitlines()[-1].startswith("gearrattle: ensemble: 100/100 runs, ")
    quiet = io.StringIO()
    with Progress(5, "x", stream=quiet, enabled=False) as bar:
        bar.update(5)
        bar.note("hello")
    assert quiet.getvalue() == ""
