"""What a run controls: a path, a timed reference or a goal configuration.

``paths`` (``f(x, y) = 0``: built-in, formula, pieces, waypoints), ``references`` (timed
references ``p_d(t)``), ``planner`` (point stabilisation by planned straight rolls),
``task`` (the tasks, what each feeds the law, and the run's discrete state).
"""
