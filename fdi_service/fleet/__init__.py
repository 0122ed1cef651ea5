"""Fleet screening: many logs replayed on local processes or a Dask cluster, results as Parquet.

A thin shell around :func:`fdi_service.replay.replay_log`: :mod:`.discover` finds the logs,
:mod:`.flight` replays one log into one row (and its events), :mod:`.score` compares a row with
the truth file beside the log, :mod:`.tables` turns rows into Parquet, :mod:`.runner` maps
the work over an executor, :mod:`.cluster` holds the Dask settings a fleet run wants.
"""
