"""One run from a configuration and its records.

``simulate`` (build, integrate, record: :func:`bhq.engine.run.simulate.run_sim`),
``metrics`` (metrics.json and the convergence verdict), ``result`` (``SimResult``),
``outputs`` (trajectory.csv, metrics.json as bytes), ``folders`` (output folders, replaced
as a whole or not at all), ``progress`` (the progress bar).
"""
