"""Loading a model and binding its generated closed loops.

``load`` (a generated module, a model file generated on first use, the cache), ``schemes``
(what a law asks of an integrator: ``SCHEMES``), ``loop`` (a closed or open loop with its
task, gains, parameters and disturbance bound), ``fusion`` (a loop fused with its path),
``disturbance`` (d on the inputs).
"""
