"""bhq.engine.integrate: the integration schemes, each written once.

* :mod:`.batch` — N robots at once (``bhq sweep``): :func:`.batch.integrate` and
  :func:`.batch.choose_dt`, by the scheme of the loop's law;
* :mod:`.schemes` — which scheme integrates which kind of law (smooth, stiff, set-valued):
  the registry ``SCHEMES``;
* :mod:`.rk4` — the fixed-step RK4 batch and its step check (step doubling);
* :mod:`.setvalued` — the set-valued (linear-implicit) Euler of a set-valued law, its
  switch solve and its step check;
* :mod:`.robots` — the robots of a batch (plants, starts, disturbances) and their outcome;
* :mod:`.stop` — the stop rules every scheme applies (diverged, gimbal lock) and their codes;
* :mod:`.adaptive` — one run (``bhq sim``) step by step with an adaptive solver, with its
  events, its gimbal-lock search, its stall and deadline checks;
* :mod:`.dense` — the samples of an adaptive step from its dense output, checked;
* :mod:`.causes` — the messages that name a non-finite value of a run;
* :mod:`.stepper` — the solvers' base (SciPy's ``OdeSolver`` shape) and the initial step;
* :mod:`.dop853`, :mod:`.radau` — bhq's own DOP853 (on lists) and Radau IIA;
* :mod:`.compiled` — the optional numba backend (the kernels, and the one place that
  chooses a job's backend).

A new integrator goes into a module of its own here and into ``SCHEMES``
(:mod:`.schemes`) for the kind of law it integrates; a one-run solver subclasses
:class:`.stepper.Stepper`.
"""
