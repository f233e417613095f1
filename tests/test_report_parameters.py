"""study/report.py's table of open parameters reads the model file bounded: the values as written
when it is a regular file, only the assembled system's when it is not (a FIFO does not block)."""
from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "paper_idle.toml"


@pytest.fixture(scope="module")
def sim():
    from gearrattle.runs.assembled import AssembledModel

    return AssembledModel(MODEL)


def _study(sim, path):
    from gearrattle.study.study_data import Study

    return Study(cases=[], meshes=["mesh1", "mesh2"], b={}, m_eq={"mesh1": 0.5}, options={"transient": 2.0,
                 "t_end": 3.0, "ensemble": 8}, model_path=path, sim=sim, h1s=[0.0], h2s=[0.0])


def _row(rows, what):
    return next(r for r in rows if r[0].startswith(what))


def test_open_parameters_quote_the_model_file(sim):
    from gearrattle.study.report import open_parameters

    rows = open_parameters(_study(sim, MODEL))
    assert "c_γ = " in _row(rows, "k_p of mesh1")[2] and "c_γ = None" not in _row(rows, "k_p of mesh1")[2]
    assert "N/m" in _row(rows, "k_p of mesh1")[2]


def test_open_parameters_do_not_block_on_a_fifo(sim, tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    from gearrattle.study.report import open_parameters

    fifo = tmp_path / "model.toml"
    os.mkfifo(fifo)
    out = {}
    worker = threading.Thread(target=lambda: out.setdefault("rows", open_parameters(_study(sim, fifo))), daemon=True)
    worker.start()
    worker.join(60)                                    # a plain open() blocks here without a writer
    assert "rows" in out, "open_parameters blocked on a FIFO"
    k_p = _row(out["rows"], "k_p of mesh1")[2]
    assert "c_γ = —" in k_p and "N/m" in k_p           # the system's value, the file's missing
