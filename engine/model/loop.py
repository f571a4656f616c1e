"""A closed loop ready to integrate: a model's generated ``rhs_<controller>`` with its task,
gains, parameters and disturbance bound.

The task (:mod:`bhq.engine.tasks.task`) says which loop — ``rhs_<controller>`` (path following,
fed fv) or ``rhs_<controller>_traj`` (trajectory tracking and goals, fed ref) — and what its
input is; the input is computed by the run's :class:`bhq.engine.tasks.task.TaskState` (the
active segment or plan) and passed in.

Every law is generated (:mod:`bhq.codegen.loops`); this module only binds arguments.  The
state is ``y = [q | v | controller states]`` (the kinematic loop: ``[q]``; the open loop:
``[q | v]``) and every generated loop returns one flat column

    [dy | tau (n_u) | a (n_v) | vc (2) | den | s (2, SMC only)]

(see the generated module's docstrings), from which :class:`Loop` slices.  The loop is
bound fused with its path (:mod:`bhq.engine.model.fusion`: ``<loop>__<path>``, the path's
derivatives computed inside), and its arguments by the generated signature, so a
controller added later binds the same way.  The same generated function serves one state
(its scalar form, plain floats in and out, for the adaptive integrator of ``bhq sim``) and
a batch (its array form, with a leading batch axis and per-robot plant parameters and
disturbance, for ``bhq sweep`` and for the records of every run).
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bhq.engine.model.disturbance import Disturbance
from bhq.engine.model.fusion import fused
from bhq.engine.model.load import Model
from bhq.engine.model.schemes import OPEN_LOOP_SCHEME, SET_VALUED, resolve_scheme, scheme_entry
from bhq.engine.tasks.paths import PathFunction
from bhq.engine.tasks.task import PathTask, Task, tasks_key
from bhq.errors import BhqError

__all__ = ["Loop", "OPEN_LOOP", "STATE_ROLES", "rows_call", "Gen", "check_controller"]

#: The controller name of an open-loop run (inputs given as functions of t).
OPEN_LOOP = "open-loop"
#: A controller's own states by their role, as the code generator names them
#: (:mod:`bhq.codegen.closedloop`): the run time starts and records them by role, never by
#: the controller's name (:meth:`Loop.states_of`).
STATE_ROLES = {
    "filter": re.compile(r"eps\d+"),  # ε = τ − τ_c of a torque filter (Eq. 29)
    "desired": re.compile(r"zd\d+"),  # the law's desired coordinates z_d (Eq. 41)
    "estimates": re.compile(r"P_hat_\w+"),  # the adaptive estimates P̂ (Eq. 51)
}


def rows_call(fn: Callable, *args: Any) -> np.ndarray:
    """Call a generated batch function; a batch of one row goes through its scalar form.

    Arguments of shape (1, k) are passed as (k,), so the generated function dispatches to
    its ``math`` path (NumPy ufuncs on one-element arrays cost a microsecond each); the
    result gets its batch axis back.

    Parameters
    ----------
    fn : callable
        A generated function (batch form).
    *args : array_like
        Its arguments, the first with the batch axis.

    Returns
    -------
    ndarray
        Its result, with the batch axis.
    """
    arrs = [np.asarray(a, dtype=float) for a in args]
    if arrs[0].ndim == 2 and arrs[0].shape[0] == 1:
        one = [a[0] if a.ndim == 2 else a for a in arrs]
        return np.asarray(fn(*one), dtype=float)[None, ...]
    return fn(*arrs)


def _first_row(a: Any) -> Any:
    if isinstance(a, np.ndarray):
        return a[0].tolist() if a.ndim == 2 else a.tolist()
    return a


class Gen:
    """A generated closed-loop-style function with its scalar form.

    ``Gen(batch_fn, scalar_fn)(*args)``: a batch of one row (first argument of shape
    (1, k)) goes through the scalar form on plain lists — no NumPy per operation, no array
    per argument — and gets its batch axis back; larger batches go to the batch form.
    Constant arguments may be given as lists.
    """

    __slots__ = ("batch", "one")

    def __init__(self, batch_fn: Callable, scalar_fn: Callable) -> None:
        self.batch, self.one = batch_fn, scalar_fn

    @classmethod
    def of(cls, module: Any, name: str) -> Gen:
        return cls(getattr(module, name), getattr(module, f"{name}_1"))

    def __call__(self, *args: Any) -> np.ndarray:
        if args[0].shape[0] == 1:
            try:
                return np.array([self.one(*[_first_row(a) for a in args])])
            except (ArithmeticError, ValueError):
                pass  # exactly singular (a zero pivot): the array form gives inf/nan instead
        with np.errstate(all="ignore"):
            return self.batch(*args)


def check_controller(model: Model, controller: str) -> None:
    """A controller ``model`` carries (or the open loop), else one line naming those it does.

    Parameters
    ----------
    model : Model
        The model.
    controller : str
        The controller asked for.

    Raises
    ------
    BhqError
        The model does not carry it.
    """
    if controller != OPEN_LOOP and controller not in model.controllers:
        raise BhqError(
            f"model {model.name} has no controller {controller!r}; it carries: "
            f"{', '.join(model.controllers)}, {OPEN_LOOP}"
        )


@dataclass
class Loop:
    """One closed (or open) loop.

    Parameters
    ----------
    model : Model
    controller : str
        One of ``model.controllers`` or :data:`OPEN_LOOP`.
    path : PathFunction or None
        The reference path (for the open loop: only for e_p in the records); None for a
        trajectory or goal task.
    g : list of float
        The controller's gains, in ``model.gains(controller)`` order.
    pc, pp : ndarray
        The controller's and the plant's parameter vectors.
    disturbance : Disturbance
    inputs : callable or None
        Open loop: ``inputs(t) -> tuple of n_u floats`` (N m).
    task : Task or None
        What the loop controls; default ``PathTask(path)``.

    Attributes
    ----------
    scheme : dict
        What the loop asks of an integrator: the ``SCHEMES`` entry of its controller with
        ``smoothed_by`` resolved for its gains ``g`` (:mod:`bhq.engine.model.schemes`); the
        open loop's is :data:`~bhq.engine.model.schemes.OPEN_LOOP_SCHEME`.
    """

    model: Model
    controller: str
    path: PathFunction | None
    g: list[float]
    pc: np.ndarray
    pp: np.ndarray
    disturbance: Disturbance
    inputs: Callable[[float], tuple] | None = None
    task: Task | None = None
    _fn1: Any = field(init=False, repr=False)
    _fnb: Any = field(init=False, repr=False)
    fused: Any = field(init=False, repr=False)
    scheme: dict[str, Any] = field(init=False, repr=False)
    #: Whether the law is set-valued (smoothed or not): it also returns its surface s.
    switching: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mod = self.model.module
        if self.task is None:
            self.task = PathTask(self.path)
        suffix = self.task.suffix
        name = "plant" if self.controller == OPEN_LOOP else f"rhs_{self.controller}{suffix}"
        self._check_task()
        if not hasattr(mod, name):
            raise BhqError(
                f"model {self.model.name} has no {self.task.kind} closed loop for controller "
                f"{self.controller!r} ({name}); regenerate it with bhq generate"
            )
        self.suffix = suffix
        self._fn1, self._fnb = getattr(mod, f"{name}_1"), getattr(mod, name)
        self.fused = None
        if self.controller == OPEN_LOOP:
            self._args = ("y", "tau", "d", "pp")
        else:
            # the arguments after y and the law's input (fv or ref)
            self._args = ("y", *tuple(inspect.signature(self._fnb).parameters)[2:])
            if self.task.kind == "path" and len(self.path.segments) <= 1:
                # A single path: the loop fused with it (bhq.engine.model.fusion), fv computed
                # inside; a path made of pieces or a reference feeds the generic loop.
                self.fused = fused(mod, name, self.path)
        self.pc = np.asarray(self.pc, dtype=float)
        self.pp = np.asarray(self.pp, dtype=float)
        self.dP = self.model.P(self.pc) - self.model.P(self.pp)
        self._d1 = self.disturbance.channels(self.model.n_u)
        self.scheme = self._scheme()

    def _check_task(self) -> None:
        """The controller is the model's and has a closed loop for the task."""
        mod = self.model.module
        check_controller(self.model, self.controller)
        if self.controller == OPEN_LOOP and self.task.kind != "path":
            raise BhqError(
                f"--controller {OPEN_LOOP} follows no {self.task.kind}; give a controller"
            )
        tasks = getattr(mod, "TASKS", {}).get(self.controller)
        need = tasks_key(self.task.kind)
        if self.controller != OPEN_LOOP and tasks is not None and need not in tasks:
            able = [c for c, ts in mod.TASKS.items() if need in ts]
            raise BhqError(
                f"controller {self.controller!r} of model {self.model.name} follows "
                f"{' and '.join(tasks)} only, no {self.task.kind}; for a {self.task.kind} give "
                f"--controller {' or '.join(able) if able else '(none of this model)'}"
            )

    def _scheme(self) -> dict[str, Any]:
        """The loop's scheme (see the class docstring); sets :attr:`switching`."""
        if self.controller == OPEN_LOOP:
            self.switching = False
            return dict(OPEN_LOOP_SCHEME)
        entry = scheme_entry(self.model.module, self.controller, self.model.name)
        # A set-valued law (its sgn(s) smoothed or not) switches on a surface s (Eq. 41),
        # which its generated function returns last.
        self.switching = entry["kind"] == SET_VALUED
        gains = dict(zip(self.model.gains(self.controller), self.g, strict=True))
        return resolve_scheme(entry, lambda name: float(gains.get(name, 0.0)))

    @property
    def args(self) -> tuple[str, ...]:
        """The generated loop's argument names, ``y`` first then those after the law's
        input (fv or ref): ``("y", "d", "g", "pc", "pp", "dP")`` and the like."""
        return self._args

    # -- layout --------------------------------------------------------------------------
    @property
    def kinematic(self) -> bool:
        """Whether the loop integrates no dynamics: its generated function takes no input
        disturbance d (no inputs drive it), so its state is q alone (the kinematic loop,
        the paper's Step 1)."""
        return self.controller != OPEN_LOOP and "d" not in self._args

    @property
    def dynamic(self) -> bool:
        return not self.kinematic

    @property
    def state_names(self) -> tuple[str, ...]:
        if self.controller == OPEN_LOOP:
            return ()
        return self.model.states(self.controller)

    @property
    def n_y(self) -> int:
        m = self.model
        return m.n_q + (0 if self.kinematic else m.n_v + len(self.state_names))

    @property
    def slices(self) -> dict[str, slice]:
        """Where each output lies in the generated loop's flat column."""
        m = self.model
        ny = self.n_y
        if self.controller == OPEN_LOOP:
            return {"dy": slice(0, ny), "a": slice(ny, ny + m.n_v)}
        out = {"dy": slice(0, ny)}
        k = ny
        for key, n in (("tau", m.n_u), ("a", m.n_v), ("vc", 2), ("den", 1), ("s", 2)):
            if key == "s" and not self.switching:
                break
            out[key] = slice(k, k + n)
            k += n
        return out

    def states_of(self, role: str) -> list[int]:
        """Where the controller's states of a role lie among its states (``state_names``).

        The roles are the code generator's names for them (:data:`STATE_ROLES`): the
        torque filter's error ε = τ − τ_c (Eq. 29), the law's desired coordinates z_d
        (Eq. 41), the adaptive estimates P̂ (Eq. 51).

        Parameters
        ----------
        role : {"filter", "desired", "estimates"}
            The role.

        Returns
        -------
        list of int
            Indices into ``state_names`` (empty: the law has none).
        """
        pattern = STATE_ROLES[role]
        return [j for j, n in enumerate(self.state_names) if pattern.fullmatch(n)]

    def initial_state(self, q0, v0, tau0=None, P0=None) -> np.ndarray:
        """``y(0)``: the controller's states as the paper starts them.

        A torque filter (the PD's): ε(0) = τ(0) − τ_c(0), zero by default (τ(0) = τ_c(0));
        desired coordinates (the SMC's): z_d(0) = z(0); estimates: P̂(0) = ``P0`` (zeros by
        default).

        Parameters
        ----------
        q0, v0 : array_like
            The start (v0 None: at rest).
        tau0 : array_like, optional
            The initial torque of a law with a torque filter.
        P0 : array_like, optional
            The initial estimates of an adaptive law.

        Returns
        -------
        ndarray
            ``y(0)``, shape (n_y,).
        """
        m = self.model
        q0 = np.asarray(q0, dtype=float)
        if self.kinematic:
            return q0.copy()
        v0 = np.zeros(m.n_v) if v0 is None else np.asarray(v0, dtype=float)
        y = np.concatenate([q0, v0, np.zeros(len(self.state_names))])
        k = m.n_q + m.n_v
        filt, desired, est = (self.states_of(r) for r in ("filter", "desired", "estimates"))
        if filt and tau0 is not None:
            tau_c = self.evaluate(0.0, y[None])["tau"][0]
            y[[k + j for j in filt]] = np.asarray(tau0, dtype=float) - tau_c
        if desired:
            y[[k + j for j in desired]] = q0[list(m.module.LAW_Q)]
        if est and P0 is not None:
            y[[k + j for j in est]] = np.asarray(P0, dtype=float)
        return y

    # -- one state: the adaptive integrator's hot path -------------------------------------
    def scalar(
        self, inp: Callable[[float, list], tuple] | None = None
    ) -> Callable[[float, list], tuple]:
        """``f(t, y) -> tuple``: the loop's flat output column at one state.

        ``y`` is a list of floats; nothing is packed into arrays.  ``inp(t, y)``: the law's
        input (a :meth:`bhq.engine.tasks.task.TaskState.scalar_input`); default the path's fv.
        """
        fn, d1 = self._fn1, self._d1
        g, pc, pp, dP = list(self.g), self.pc.tolist(), self.pp.tolist(), self.dP.tolist()
        if self.controller == OPEN_LOOP:
            inputs = self.inputs
            return lambda t, y: fn(y, inputs(t), d1(t), pp)
        names = self._args[1:]
        inside = inp is None and self.fused is not None  # fv computed in the fused form
        if inp is None and not inside:
            path = self.path.scalar

            def inp(t, y):
                return path(y[:2])

        # The common signatures bound directly (a lambda per call costs the least); a
        # disturbance that does not vary is bound as its value.
        if inside:
            fn = self.fused.scalar
            if names == ("g", "pc", "pp"):
                return lambda t, y: fn(y, g, pc, pp)
            if self.disturbance.kind != "sin" and names[0] == "d":
                d0 = d1(0.0)
                if names == ("d", "g", "pc", "pp", "dP"):
                    return lambda t, y: fn(y, d0, g, pc, pp, dP)
                if names == ("d", "g", "pc", "pp"):
                    return lambda t, y: fn(y, d0, g, pc, pp)
            if names == ("d", "g", "pc", "pp", "dP"):
                return lambda t, y: fn(y, d1(t), g, pc, pp, dP)
            if names == ("d", "g", "pc", "pp"):
                return lambda t, y: fn(y, d1(t), g, pc, pp)
        elif names == ("g", "pc", "pp"):
            return lambda t, y: fn(y, inp(t, y), g, pc, pp)
        elif names == ("d", "g", "pc", "pp", "dP"):
            return lambda t, y: fn(y, inp(t, y), d1(t), g, pc, pp, dP)
        elif names == ("d", "g", "pc", "pp"):
            return lambda t, y: fn(y, inp(t, y), d1(t), g, pc, pp)
        const = {"g": g, "pc": pc, "pp": pp, "dP": dP}

        def rest(t):
            return [d1(t) if n == "d" else const[n] for n in names]

        if inside:
            return lambda t, y: fn(y, *rest(t))
        return lambda t, y: fn(y, inp(t, y), *rest(t))

    # -- a batch: records and sweeps --------------------------------------------------------
    def batch(
        self,
        t: float | np.ndarray,
        Y: np.ndarray,
        pp: np.ndarray | None = None,
        d: np.ndarray | None = None,
        inp: np.ndarray | None = None,
    ) -> np.ndarray:
        """The flat output column for a batch ``Y`` (N, n_y): (N, n_out).

        ``pp`` (N, n_p) are per-robot plant parameters (default this loop's), ``d``
        (N, n_u) the disturbance (default this loop's at ``t``; ``t`` may be (N,) then),
        ``inp`` (N, 6) the law's input (default the task's without a run's discrete state,
        :meth:`bhq.engine.tasks.task.Task.input_static`).
        """
        fn = self._fnb
        pp = self.pp if pp is None else pp
        if d is None:
            tt = np.broadcast_to(np.asarray(t, dtype=float), (Y.shape[0],))
            d = np.array([self._d1(float(ti)) for ti in tt]).reshape(Y.shape[0], -1)
        if self.controller == OPEN_LOOP:
            tt = np.broadcast_to(np.asarray(t, dtype=float), (Y.shape[0],))
            u = np.array([self.inputs(float(ti)) for ti in tt], dtype=float).reshape(Y.shape[0], -1)
            return rows_call(fn, Y, u, d, pp)
        vals = {"d": d, "g": self.g, "pc": self.pc, "pp": pp}
        if "dP" in self._args:
            vals["dP"] = self.model.P(self.pc) - self.model.P(pp)
        rest = [vals[n] for n in self._args[1:]]
        if inp is None and self.fused is not None:
            return rows_call(self.fused.batch, Y, *rest)
        fv = self.task.input_static(t, Y) if inp is None else inp
        return rows_call(fn, Y, fv, *rest)

    def evaluate(self, t: float | np.ndarray, Y: np.ndarray, **kw) -> dict[str, np.ndarray]:
        """The named outputs for a batch (``dy``, ``tau``, ``a``, ``vc``, ``den``, ``s``,
        and ``e_p``, the task's error); the open loop's ``tau`` are its inputs, ``vc``/``den``
        NaN.  ``inp`` (N, 6): the law's input (see :meth:`batch`)."""
        if kw.get("inp") is None and self.controller != OPEN_LOOP:
            kw["inp"] = self.task.input_static(t, Y)
        with np.errstate(all="ignore"):
            out = self.batch(t, Y, **kw)
        res = {k: out[:, s] for k, s in self.slices.items()}
        if "den" in res:
            res["den"] = res["den"][:, 0]
        n = Y.shape[0]
        if self.controller == OPEN_LOOP:
            tt = np.broadcast_to(np.asarray(t, dtype=float), (n,))
            res["tau"] = np.array([self.inputs(float(ti)) for ti in tt], dtype=float).reshape(n, -1)
            res["vc"] = np.full((n, 2), np.nan)
            with np.errstate(all="ignore"):
                res["den"] = np.asarray(
                    self.model.module.denominator(Y[:, : self.model.n_q], self.path(Y[:, :2]))
                )
        with np.errstate(all="ignore"):
            if self.controller == OPEN_LOOP:
                res["e_p"] = self.path(Y[:, :2])[:, 0]
            else:
                res["e_p"] = self.task.error(Y, kw["inp"])
        return res

    def velocities(self, Y: np.ndarray, vc: np.ndarray) -> np.ndarray:
        """v of the records: the state's, or for the kinematic loop v_c in the law's slots."""
        m = self.model
        if not self.kinematic:
            return Y[:, m.n_q : m.n_q + m.n_v]
        v = np.zeros((Y.shape[0], m.n_v))
        i, j = m.module.LAW_V
        v[:, i], v[:, j] = vc[:, 0], vc[:, 1]
        return v
