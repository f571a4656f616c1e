"""The controllers the code generator knows, one module each, in ``--controller`` order.

A controller is a :class:`bhq.codegen.loops.Controller`: its name, gain names, own
states, the models it applies to, and the functions that generate its closed loop from a
model's derivation.  To add one, write a module defining ``CONTROLLER`` and list it here;
the run time learns about it from the generated module (``CONTROLLERS``, ``GAINS``,
``STATES``) and maps its gain names to settings (:mod:`bhq.engine.config`).
"""

from __future__ import annotations

from . import kinematic, pd, pendulum, smc

__all__ = ["REGISTRY"]

#: Every controller, in order.
REGISTRY = (kinematic.CONTROLLER, pd.CONTROLLER, smc.CONTROLLER, pendulum.CONTROLLER)
