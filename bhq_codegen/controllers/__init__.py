"""The controllers the code generator knows, one module each.

Each module defines a subclass of :class:`bhq.codegen.controllers.base.Controller` (its
name, gain names, own states, the models it applies to, what its closed loop asks of an
integrator, its user settings, and the functions that generate its closed loop from a
model's derivation) and an instance ``CONTROLLER``; :data:`bhq.codegen.loops.REGISTRY`
lists them in ``--controller`` order.  The run time learns about a controller from the
generated modules only: the model's (``CONTROLLERS``, ``GAINS``, ``STATES``, ``SCHEMES``)
and ``generated/controllers.py`` (``SETTINGS``, ``GAIN_SOURCES``).
"""
