"""runs.progress.Progress on a resumed step: the estimate of the time left uses this run's rate."""
import io

from gearrattle.runs.progress import Progress



def test_time_left_counts_only_the_work_of_this_run(monkeypatch):
    """A resumed sweep starts with ``initial`` units done: they took no time in this run, so they
    must not shorten the estimate of what is left."""
    import types

    import gearrattle.runs.progress as progress_mod

    now = [1000.0]
    monkeypatch.setattr(progress_mod, "time", types.SimpleNamespace(monotonic=lambda: now[0]))
    out = io.StringIO()
    with Progress(20, "sweep", stream=out, initial=10, every=0.0) as bar:
        now[0] += 50.0
        bar.update()            # 1 case in 50 s, 9 to go
    assert out.getvalue().splitlines()[:2] == ["gearrattle: sweep: 10/20 cases",
                                               "gearrattle: sweep: 11/20 cases, 50 s elapsed, ~450 s left"]
