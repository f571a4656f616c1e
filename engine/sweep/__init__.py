"""Monte-Carlo robustness sweeps (``bhq sweep``): N robots per controller, integrated in
chunks of one batch each, anywhere a chunk can run.

What lives where:

- :mod:`~bhq.engine.sweep.vary`: what is sampled (``--vary``) and the disturbance levels;
- :mod:`~bhq.engine.sweep.specs`: the sweep's specification, one ``SweepSpec`` per
  controller (``build_specs``), its closed loop, its sampled robots, its backend;
- :mod:`~bhq.engine.sweep.step`: the step check on pilot robots (``plan``);
- :mod:`~bhq.engine.sweep.chunks`: one chunk of robots through the batch integrator
  (``run_chunk``) and its runs.csv rows;
- :mod:`~bhq.engine.sweep.executors`: where chunks run (this process, a process pool, Dask);
- :mod:`~bhq.engine.sweep.summary`: summary.json (Wilson intervals, per-amplitude rates);
- :mod:`~bhq.engine.sweep.statistics`: counts and exact quantiles, chunk by chunk;
- :mod:`~bhq.engine.sweep.memory`: a sweep in memory (``run_sweep``, ``render_sweep``);
- :mod:`~bhq.engine.sweep.identity`: what makes two sweeps the same, the default folder;
- :mod:`~bhq.engine.sweep.workfolder`: the resumable work folder (manifest, chunk files);
- :mod:`~bhq.engine.sweep.store`: a sweep streamed to disk, resumable (``sweep_to_folder``).
"""
