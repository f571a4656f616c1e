"""``bhq show``: the derived objects of a model, readably or as LaTeX."""

from __future__ import annotations

__all__ = ["show_model", "identifiability_note"]


def identifiability_note(d) -> str:
    """One paragraph on which combinations of P the dynamics identifies."""
    rg = d.regressor
    L = rg.phi.cols
    names = ", ".join(str(e) for e in rg.P)
    if rg.rank == L:
        return f"regressor rank {rg.rank} of {L}: every entry of P = [{names}] is identifiable."
    lines = [f"regressor rank {rg.rank} of {L}: P = [{names}] is not fully identifiable."]
    for rel in rg.relations:
        nz = [(c, e) for c, e in zip(rel, rg.P, strict=True) if c != 0]
        if len(nz) == 2 and nz[0][0] == -nz[1][0]:
            i = list(rg.P).index(nz[0][1]) + 1
            j = list(rg.P).index(nz[1][1]) + 1
            lines.append(
                f"  the columns for {nz[0][1]} (column {i}) and {nz[1][1]} (column {j}) coincide;"
            )
        else:
            lines.append("  φ·k = 0 for k = [" + ", ".join(str(c) for c in rel) + "];")
    lines.append("  identifiable combinations: " + ", ".join(str(e) for e in rg.identifiable))
    return "\n".join(lines)


def show_model(model: str, latex: bool = False, time_limit: float | None = None) -> str:
    """Text of A, S, M̄, V̄, B̄, Ḡ, φ and P for ``model`` (a name or a path).

    A built-in (by name or by its own source file) is derived here, under a
    ``time_limit`` s alarm; a user's model file is imported and derived in a child process
    (:func:`bhq.engine.limits.run_isolated`) that is killed at ``time_limit``, so that
    nothing the file does (exit, a loop inside C) reaches this process.

    Raises
    ------
    BhqError
        One line: what the file did, a failure of the derivation, or the time limit.
    """
    from bhq.codegen.models import builtin_of, model_source

    msg = (
        f"deriving {model} took longer than --time-limit {time_limit:g} s and was abandoned; "
        "raise it with --time-limit SECONDS, or simplify the model"
        if time_limit
        else ""
    )
    builtin = builtin_of(model)
    if builtin is not None:
        from bhq.engine.limits import wall_clock_limit

        with wall_clock_limit(time_limit, msg):
            return _text(builtin, latex)
    path = model_source(model)  # an unknown name is refused here

    def work(emit):  # runs in the child
        from bhq.codegen.models import load_model as load_source

        load_source(str(path))
        emit(("loaded",))
        return _text(str(path), latex)

    from bhq.engine.model.load import run_model_file

    return run_model_file(path, work, time_limit, msg)


def _text(model: str, latex: bool) -> str:
    import sympy as sp

    from bhq.codegen.pipeline import derive

    d = derive(model)
    greek = {"alpha": "α", "beta": "β", "gamma": "γ", "phi": "φ", "psi": "ψ", "theta": "θ"}
    uni, tex = {}, {}
    for c, r in zip(d.coordinates, d.rates, strict=True):
        name = str(c)
        uni[r] = greek.get(name, name) + "\u0307"
        tex[r] = r"\dot{" + (f"\\{name}" if name in greek else name) + "}"
    for i, (z, dz) in enumerate(zip(d.zr, d.dzr, strict=True), start=1):
        uni[z], uni[dz] = f"z_r{i}", f"ż_r{i}"
        tex[z], tex[dz] = f"z_{{r{i}}}", rf"\dot{{z}}_{{r{i}}}"
    disp = {k: sp.Symbol(v) for k, v in uni.items()}
    items = [
        ("A(q)  (constraints, Eqs. 4, 6)", d.A),
        ("S(q)  (null space, q̇ = S v, Eq. 9)", d.S),
        ("M̄ = SᵀMS  (Eq. 15)", d.Mbar),
        ("V̄ = Sᵀ(MṠ + VS)  (Eq. 15)", d.Vbar),
        ("B̄ = SᵀB  (Eq. 15)", d.Bbar),
        ("Ḡ = SᵀG", d.Gbar),
        ("φ(q, q̇, z_r, ż_r)  (Eq. 44)", d.regressor.phi),
        ("P  (Eq. 43)", d.regressor.P),
    ]
    out = [f"model '{d.model.name}': {d.model.description}", ""]
    for title, expr in items:
        out.append(title)
        if latex:
            out.append(sp.latex(expr, symbol_names=tex))
        else:
            out.append(sp.pretty(expr.xreplace(disp), use_unicode=True, wrap_line=False))
        out.append("")
    out.append(identifiability_note(d))
    return "\n".join(out)
