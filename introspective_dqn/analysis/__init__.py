"""The analysis side: loading a sweep's rows (``sweep``), naming its conditions (``conditions``),
their statistics against a baseline (``summary``, formulas in ``stats``), and the curves and the
command line (``report``, ``plots``); :mod:`introspective_dqn.analyze` is its public face, and
``showcase`` runs the paper's Fig. 1 end to end.  Nothing here imports the training side."""
