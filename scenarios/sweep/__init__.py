"""Sweeps: one SIL scenario run over many cases (scenarios x controllers x seeds x start states x
variants x parameter grids), each case a task on a Dask cluster, the results one table.

``spec.py`` turns a sweep file into its cases, ``runner.py`` runs one case in a worker process,
``table.py`` keeps the results table (resumable), ``cluster.py`` hands the cases to Dask.
"""
