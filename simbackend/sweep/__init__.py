"""``snake-sim sweep``: scenes × seeds × parameters, on a local process pool or on Ray.

:mod:`~simbackend.sweep.spec` reads and validates the sweep file and expands it into runs;
:mod:`~simbackend.sweep.executors` runs them (local pool or Ray, one interface);
:mod:`~simbackend.sweep.runner` keeps them in a directory, resumably, with retries and progress;
:mod:`~simbackend.sweep.results` writes the table, the summary and the plots. docs/sweeps.md is
the user's guide.
"""
