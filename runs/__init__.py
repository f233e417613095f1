"""The runs layer: assembled models, the case schema and case runner, executors (in-process, local pool, Dask)."""
