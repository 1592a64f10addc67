"""The experiments: one module per study, and the table of them all (``registry``).

Paper tables: ``data_scale``, ``one_shot``, ``ratio``, ``scenes``, ``probe``, ``unseen``. Studies of our own:
``mechanism``, ``confirmatory`` (with ``confirmatory_pilot``), and ``demo`` (``rosa demo``). What they share
(stages, run records, statistics, reports) is in ``rosa.experiments.harness``.
"""
