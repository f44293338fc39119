"""The Model Exchange checks and the directional-derivative check.

Model Exchange (FMI 2.0 chapter 3, FMI 3.0's Model Exchange): the master integrates the
FMU's state derivatives with its own solver, here the battery's classical RK4
(:meth:`racfmu.battery.instance.Instance.me_run`). The checks here: the state machine (each
provoked error on an instance of its own), the derivatives (a function of the state set,
finite, consistent with the FMU's own co-simulation where it has one), and the directional
derivatives against central finite differences of the same FMU (and the ModelStructure's
dependencies against what the differences see). FMU states, reset and the heap per
instantiate/free cycle in Model Exchange are the co-simulation checks
(:func:`racfmu.battery.state.check_state`, :func:`racfmu.battery.reset.check_reset`,
:mod:`racfmu.battery.leak`) on the battery's RK4 run.
"""

from __future__ import annotations

import math

from racfmu.battery.instance import BatteryError, Context, Instance

#: The horizon of the co-simulation comparison, in default steps, and the RK4 substeps per
#: step of the Model Exchange side.
CS_STEPS, CS_SUBSTEPS = 10, 50
#: How far the co-simulation's own integrator may be from the RK4 of the derivatives after
#: the horizon, relative to the state's scale (its largest value): an FMU whose
#: co-simulation integrates with forward Euler at its step (as the Reference FMUs do) stays
#: within it (Dahlquist, x' = -x by Euler at 0.1 s: 0.021 after 10 steps); a co-simulation
#: that integrates other equations does not.
CS_TOLERANCE = 0.05
#: The finite differences: the step, relative to the known's nominal (or its magnitude),
#: and the agreement asked of a directional derivative (relative, with an absolute floor).
FD_STEP, FD_RTOL, FD_ATOL = 1e-6, 1e-5, 1e-8


def check_me_sequence(ctx: Context) -> None:
    """Calls the Model Exchange state machine forbids must not return OK: the continuous
    states set in event mode, an integrator step completed in event mode, the event
    iteration in continuous-time mode (FMI 2.0), the time set after terminate; each on an
    instance of its own, which is then only freed.
    """
    rule, fn = "me-sequence", ctx.fn
    x = Instance(ctx, "me-seq1")
    x.instantiate()
    x.init()  # (event mode)
    st, x0 = x.get_x()
    if st <= 1 and x.set_x(x0) == 0:
        ctx.error(rule, f"{fn('SetContinuousStates')} in event mode (after "
                  f"{fn('ExitInitializationMode')}) returned OK: the states are set in "
                  "continuous-time mode only")
    x.free()
    x = Instance(ctx, "me-seq2")
    x.instantiate()
    x.init()
    if x.completed_step()[0] == 0:
        ctx.error(rule, f"{fn('CompletedIntegratorStep')} in event mode returned OK")
    x.free()
    if ctx.version == 2:  # (FMI 3.0's Reference FMUs take fmi3UpdateDiscreteStates there)
        x = ctx.fresh("me-seq3")  # (continuous-time mode)
        if x.event_update()[0] == 0:
            ctx.error(rule, f"{fn('NewDiscreteStates')} in continuous-time mode returned OK")
        x.free()
    x = ctx.fresh("me-seq4")
    st = x.terminate()
    if st > 1:
        ctx.error(rule, f"{fn('Terminate')} in continuous-time mode returned status {st}: "
                  f"{x.last_message()}")
    elif x.set_time(ctx.t0 + ctx.h) == 0:
        ctx.error(rule, f"{fn('SetTime')} in state Terminated returned OK")
    x.free()


def _scaled(x0: list[float], nominal: list[float], f: float) -> list[float]:
    return [a + f * (n if n > 0 else 1.0) * (1 if i % 2 == 0 else -1)
            for i, (a, n) in enumerate(zip(x0, nominal, strict=True))]


def check_me_derivatives(ctx: Context) -> None:
    """The state derivatives: finite at the initial state, a function of the time, the
    states and the inputs set (the same state twice, with another set in between, gives
    the same bits), and, where the FMU has co-simulation too, its doStep over a short
    horizon within :data:`CS_TOLERANCE` of the RK4 of its derivatives (advice).
    """
    rule, fn = "me-functions", ctx.fn
    x = Instance(ctx, "me-der")
    x.instantiate()
    nxt = x.me_init()
    st, x0 = x.get_x()
    st2, nominal = x.nominals()
    st3, d0 = x.get_dx()
    if max(st, st2, st3) > 1:
        ctx.error(rule, f"reading the states, their nominals or their derivatives after "
                  f"initialization returned status {max(st, st2, st3)}: {x.last_message()}")
        x.free()
        return
    bad = [ctx.state_name(i, True) for i, d in enumerate(d0) if not math.isfinite(d)]
    if bad:
        name = "GetDerivatives" if ctx.version == 2 else "GetContinuousStateDerivatives"
        ctx.error(rule, f"{fn(name)} at the initial state returned OK with {bad[0]} not "
                  "finite")
    xa, xb = _scaled(x0, nominal, 0.01), _scaled(x0, nominal, -0.02)
    first, other, again = [], [], []
    for y, out in ((xa, first), (xb, other), (xa, again)):
        if x.set_x(y) > 1:
            raise BatteryError(f"{fn('SetContinuousStates')} of a state near the initial one "
                               f"returned an error: {x.last_message()}")
        out += x.get_dx()[1]
    x.set_x(x0)
    ctx.result.measured["derivatives_at_the_initial_state"] = d0
    if again != first:
        diff = next(i for i, (a, b) in enumerate(zip(again, first, strict=True)) if a != b)
        ctx.error(rule, f"the derivatives depend on the call history: the same states twice "
                  f"(another state set in between) gave {ctx.state_name(diff, True)} = "
                  f"{first[diff]!r}, then {again[diff]!r}")
    x.terminate()
    x.free()
    if ctx.md.coSimulation is None:
        return
    if not ctx.scalar_states:
        ctx.result.measured["co-simulation"] = "not compared: array states"
        return
    _compare_with_cs(ctx, nxt)


def _compare_with_cs(ctx: Context, nxt: float | None) -> None:
    """DoStep over :data:`CS_STEPS` default steps against the RK4 of the derivatives (the
    state variables read in co-simulation), skipped when an event falls in the horizon.
    """
    horizon = ctx.t0 + CS_STEPS * ctx.h
    if nxt is not None and nxt <= horizon:
        ctx.result.measured["co-simulation"] = f"not compared: a time event at t = {nxt:g}"
        return
    m = Instance(ctx, "me-rk4")
    m.instantiate()
    m.me_init()
    try:
        rows = m.me_run(CS_STEPS, substeps=CS_SUBSTEPS)
    except BatteryError as exc:
        ctx.result.measured["co-simulation"] = f"not compared: {exc}"
        m.free()
        return
    m.terminate()
    m.free()
    ctx.me = False
    try:
        c = Instance(ctx, "me-cs")
        c.instantiate()
        c.init()
        c.run(CS_STEPS)
        st, xs = c.get_real([v.valueReference for v in ctx.states])
        c.terminate()
        c.free()
    finally:
        ctx.me = True
    if st > 1:
        ctx.result.measured["co-simulation"] = f"not compared: reading the states returned {st}"
        return
    x_me = rows[-1][: ctx.nx]
    worst = 0.0
    for v, a, b in zip(ctx.states, xs, x_me, strict=True):
        scale = max(max(abs(r[i]) for r in rows) for i in range(ctx.nx)) or 1.0
        rel = abs(a - b) / scale
        worst = max(worst, rel)
        if rel > CS_TOLERANCE:
            ctx.warning(f"co-simulation and Model Exchange disagree: {v.name} after "
                        f"{CS_STEPS} steps of {ctx.h:g} s is {a!r} by doStep, {b!r} by RK4 of "
                        f"the derivatives ({rel:.2g} of its scale, more than {CS_TOLERANCE:g})")
    ctx.result.measured["co-simulation_vs_rk4"] = worst


def check_directional(ctx: Context) -> None:
    """Every (unknown, known) pair: the FMU's directional derivative against central finite
    differences of the same FMU (step :data:`FD_STEP` of the known's nominal, agreement
    :data:`FD_RTOL`), in Model Exchange (unknowns: the state derivatives and the outputs;
    knowns: the states and the inputs) where it has it, else in co-simulation (the outputs
    in the inputs); a pair the ModelStructure leaves out must have a zero derivative;
    FMI 3.0's adjoint derivatives are the transposed directional ones.
    """
    attr = "providesDirectionalDerivative" if ctx.version == 2 else \
        "providesDirectionalDerivatives"
    if not ctx.capability(attr):
        ctx.result.measured["skipped"] = f"{attr} is false"
        return
    if not ctx.scalar_states:
        ctx.result.measured["skipped"] = "array states (the battery checks scalar ones)"
        return
    x = ctx.fresh("directional", steps=3)
    if ctx.me:
        nominal = x.nominals()[1]
        knowns = [*ctx.states, *ctx.inputs]
        unknowns = [*ctx.derivatives, *ctx.outputs]
    else:
        nominal = []
        knowns, unknowns = list(ctx.inputs), list(ctx.outputs)
    if not knowns or not unknowns:
        ctx.result.measured["skipped"] = "no known or no unknown"
        x.free()
        return
    k_vrs = [v.valueReference for v in knowns]
    u_vrs = [v.valueReference for v in unknowns]
    _, kv = x.get_real(k_vrs)
    declared = {u.variable.valueReference: (None if u.dependencies is None else
                                            {d.valueReference for d in u.dependencies})
                for u in (*ctx.md.derivatives, *ctx.md.outputs)}

    def unknowns_at(values: list[float]) -> list[float]:
        if ctx.me:
            x.set_x(values[: ctx.nx])
            if len(values) > ctx.nx:
                x.set_real(k_vrs[ctx.nx:], values[ctx.nx:])
            d = x.get_dx()[1]
            return d + x.get_real(u_vrs[ctx.nx:])[1]
        x.set_real(k_vrs, values)
        return x.get_real(u_vrs)[1]

    checked = worst = 0
    jac: list[list[float]] = []
    for j, k in enumerate(knowns):
        nom = nominal[j] if j < len(nominal) and nominal[j] > 0 else \
            float(getattr(k, "nominal", None) or 1.0)
        h = FD_STEP * max(nom, abs(kv[j]))
        up, down = list(kv), list(kv)
        up[j] += h
        down[j] -= h
        fd = [(a - b) / (2 * h) for a, b in zip(unknowns_at(up), unknowns_at(down),
                                                  strict=True)]
        unknowns_at(kv)
        st, col = x.directional(u_vrs, [k.valueReference], [1.0])
        if st > 1:
            ctx.error("partials", f"{ctx.fn('GetDirectionalDerivative')} in {k.name} returned "
                      f"status {st} although {attr} is true: {x.last_message()}")
            x.free()
            return
        jac.append(col)
        for i, u in enumerate(unknowns):
            if u.valueReference == k.valueReference:  # (an output that is a state: a known)
                continue
            deps = declared.get(u.valueReference)
            if deps is not None and k.valueReference not in deps:
                if abs(fd[i]) > FD_ATOL + FD_RTOL * max(abs(v) for v in fd) or col[i] != 0.0:
                    ctx.error("structure", f"{u.name} changes with {k.name} (finite "
                              f"difference {fd[i]:.6g}, directional derivative {col[i]:.6g}) "
                              "but its dependencies in the ModelStructure leave it out")
                continue
            checked += 1
            err = abs(col[i] - fd[i])
            worst = max(worst, err / max(abs(fd[i]), 1e-300))
            if err > FD_ATOL + FD_RTOL * max(abs(fd[i]), abs(col[i])):
                ctx.error("partials", f"d {u.name} / d {k.name}: the directional derivative "
                          f"is {col[i]!r}, central finite differences give {fd[i]!r} (step "
                          f"{h:.3g})")
    if ctx.version == 3 and ctx.capability("providesAdjointDerivatives"):
        for i, u in enumerate(unknowns):
            st, row = x.directional([u.valueReference], k_vrs, [1.0], adjoint=True)
            want = [c[i] for c in jac]
            if st > 1 or any(abs(a - b) > 1e-12 * max(1.0, abs(b))
                             for a, b in zip(row, want, strict=True)):
                ctx.error("partials", f"fmi3GetAdjointDerivative of {u.name} (status {st}) "
                          f"is not the transposed directional derivative: {row} against "
                          f"{want}")
    ctx.result.measured.update(pairs_checked=checked, worst_relative_difference=worst)
    x.terminate()
    x.free()
