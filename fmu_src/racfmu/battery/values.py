"""The value checks: non-finite inputs, wrong value references and types, the getters."""

from __future__ import annotations

import math

from racfmu.battery.instance import Context


def check_nonfinite(ctx: Context) -> None:
    """A NaN or infinite input accepted with OK (advice: FMI does not forbid it)."""
    for v in ctx.inputs:
        for bad in (math.nan, math.inf):
            x = ctx.fresh(f"nonfinite-{v.valueReference}", steps=1)
            st = x.set_real([v.valueReference], [bad])
            if st == 0:
                out = [o.valueReference for o in ctx.outputs]
                st = max(x.get_real(out)[0] if out else 0, x.step(ctx.t0 + ctx.h, ctx.h))
            if st == 0:
                ctx.warning(f"input {v.name} = {bad} accepted with OK (the standard allows "
                            "it; a physical model would say what it cannot compute)")
            x.free()


def check_references(ctx: Context) -> None:
    """Unknown value references, wrong types, fixed parameters and outputs set after
    initialization: not OK (each probe on its own instance).
    """
    rule, real = "values", ctx.fn("SetReal" if ctx.version == 2 else "SetFloat64")
    get_real = ctx.fn("GetReal" if ctx.version == 2 else "GetFloat64")
    used = {v.valueReference for v in ctx.md.modelVariables}
    unknown = max(used, default=0) + 1000
    x = ctx.fresh("refs1", init=False)
    if x.set_real([unknown], [0.0]) == 0:
        ctx.error(rule, f"{real} on the unknown value reference {unknown} returned OK")
    x.free()
    x = ctx.fresh("refs2")
    if x.get_real([unknown])[0] == 0:
        ctx.error(rule, f"{get_real} on the unknown value reference {unknown} returned OK")
    x.free()
    # (FMI 2.0 numbers value references per type: a Real may share an Integer's number)
    real_vrs = {v.valueReference for v in ctx.md.modelVariables if v.type in ("Real",
                                                                               "Float64")}
    int_vrs = {v.valueReference for v in ctx.md.modelVariables if v.type in ("Integer",
                                                                              "Int32")}
    ints = [v for v in ctx.md.modelVariables if v.type in ("Integer", "Int32")
            and v.causality in ("parameter", "input") and v.valueReference not in real_vrs]
    if ints:
        x = ctx.fresh("refs3", init=False)
        if x.set_real([ints[0].valueReference], [1.0]) == 0:
            ctx.error(rule, f"{real} on {ints[0].type} {ints[0].name} returned OK")
        x.free()
    reals = [v for v in ctx.scalars if v.valueReference not in int_vrs]
    if reals:
        x = ctx.fresh("refs4")
        fn = ctx.fn("GetInteger" if ctx.version == 2 else "GetInt32")
        if x.get_int(reals[0].valueReference) == 0:
            ctx.error(rule, f"{fn} on {reals[0].type} {reals[0].name} returned OK")
        x.free()
    # the master may not make these calls; an FMU that carries them out is lenient (advice)
    fixed = [v for v in ctx.scalars if v.causality == "parameter" and v.variability == "fixed"]
    if fixed:
        x = ctx.fresh("refs5", steps=1)
        start = float(fixed[0].start) if fixed[0].start not in (None, "") else 0.0
        if x.set_real([fixed[0].valueReference], [start]) == 0:
            ctx.warning(f"{real} on the fixed parameter {fixed[0].name} after initialization "
                        f"returned OK (the master may not make this call: "
                        f"{ctx.rules['values']})")
        x.free()
    if ctx.outputs:
        x = ctx.fresh("refs6", steps=1)
        if x.set_real([ctx.outputs[0].valueReference], [0.0]) == 0:
            ctx.warning(f"{real} on the output {ctx.outputs[0].name} returned OK (the master "
                        f"may not make this call: {ctx.rules['values']})")
        x.free()


def check_getters(ctx: Context) -> None:
    """After initialization and after a step, every scalar Real / Float64 and Integer /
    Int32 variable read with its type's getter, one at a time, the independent variable
    included (fmusim reads them all so): a refusal is the FMU's error. FMI 3.0 says of the
    independent variable that its value may be inquired with fmi3Get{VariableType}
    (section 2.4.7.4); FMI 2.0 says nothing of it, so there a refusal is advice.
    """
    ints = [v for v in ctx.md.modelVariables if v.type in ("Integer", "Int32")
            and not getattr(v, "dimensions", None)]
    for steps, when in ((0, "after initialization"), (1, "after one step")):
        x = ctx.fresh(f"getters{steps}", steps=steps)
        for v in ctx.scalars + ints:
            real = v.type in ("Real", "Float64")
            st = x.get_real([v.valueReference])[0] if real else x.get_int(v.valueReference)
            if st <= 1:
                continue
            fn = ctx.fn(("GetReal" if ctx.version == 2 else "GetFloat64") if real else
                        ("GetInteger" if ctx.version == 2 else "GetInt32"))
            what = (f"{fn} of {v.causality} {v.name} (value reference {v.valueReference}) "
                    f"{when} returned status {st}: {x.last_message()}")
            if v.causality == "independent" and ctx.version == 2:
                ctx.warning(f"{what} (FMI 2.0 does not say it must be readable; fmusim "
                            "reads it)")
            elif v.causality == "independent":
                ctx.error("values", f"{what} (section 2.4.7.4: the independent variable's "
                          "value may be inquired with fmi3Get{VariableType})")
            else:
                ctx.error("values", what)
            x.free()  # (a refusal may leave the instance in its error state: a new one)
            x = ctx.fresh(f"getters{steps}-{v.valueReference}", steps=steps)
        x.free()


