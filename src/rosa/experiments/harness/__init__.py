"""The plumbing every experiment shares, apart from the experiments themselves (``rosa.experiments.<study>``):

* ``runner``: the cached, resumable stages (data, pretraining, training, evaluation), keyed by their configs;
* ``concurrent``: training and evaluating two arms at once on a CPU;
* ``records``: the committed outcomes of finished runs;
* ``study``: the paper tables' scales and ``Experiment``, their arms, seeds and output;
* ``offline``: measurements of a trained run without the simulator loop (keyframe and state errors, priors);
* ``stats``: p values, intervals and power;
* ``report``: tables and plots as Markdown and HTML.
"""
