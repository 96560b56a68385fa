"""Parameter studies on the offline core: ``uw-manipulator sweep`` and ``uw-manipulator tune``.

* :mod:`.spec` reads and validates a study spec (INTERFACES.md, Studies) against the parameter
  schema, before anything runs;
* :mod:`.sampling` turns its ``vary`` block into samples (grids, uniform, normal, ± relative),
  the same for a given seed whatever else changes;
* :mod:`.runner` runs one (sample, controller) in the compiled closed loop and summarises it;
* :mod:`.engine` spreads runs over a Dask cluster with a progress bar;
* :mod:`.table` writes and reads ``runs.parquet`` / ``runs.csv``;
* :mod:`.report` makes ``report/`` of a sweep; :mod:`.tune` is the Optuna gain search;
* :mod:`.commands` are the two commands behind :mod:`uw_manipulator.cli`.

Nothing here is imported by the other commands: dask, optuna, pyarrow and matplotlib load only
when a study runs.
"""
