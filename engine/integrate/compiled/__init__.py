"""The optional compiled backend: numba (``pip install bhq[fast]``), cached on disk.

Each scheme's arithmetic is written once, as plain Python kernels that numba compiles and
CPython can run as they are; only the binding of a model's generated functions is text.

* :mod:`.backend` — which backend a job runs on (numpy, numba, or the kernels interpreted),
  chosen once at the top of the job (:func:`.backend.choose_backend`);
* :mod:`.common`, :mod:`.kernels_rk4`, :mod:`.kernels_setvalued`, :mod:`.kernels_dop853` —
  the kernels: the stop rule and disturbance of one robot, RK4, the set-valued implicit
  Euler with its switch solve, DOP853 with its dense output;
* :mod:`.bound` — the interface of the functions a loop binds for the kernels;
* :mod:`.source` — one loop's module: the generated functions' text and their bindings,
  cached under ``<bhq cache>/numba``, with the kernels bound to it;
* :mod:`.drivers` — the schemes as the engine calls them (:func:`.drivers.integrate_rk4`,
  :func:`.drivers.integrate_smc`, :func:`.drivers.adaptive_solver`).
"""
