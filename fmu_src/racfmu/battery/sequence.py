"""The call-sequence check: calls the state machine forbids, each on an instance of its own."""

from __future__ import annotations

from racfmu.battery.instance import Context


def check_sequence(ctx: Context) -> None:
    """Calls the state machine forbids must not return OK; each on its own instance."""
    rule = "sequence"
    x = ctx.fresh("seq1", init=False)
    if x.step(ctx.t0, ctx.h) == 0:
        ctx.error(rule, f"{ctx.fn('DoStep')} in state Instantiated (before initialization) "
                  "returned OK")
    x.free()
    x = ctx.fresh("seq2", steps=2)
    st = x.terminate()
    if st > 1:
        ctx.error(rule, f"{ctx.fn('Terminate')} after steps returned status {st}: "
                  f"{x.last_message()}")
        x.free()
        return
    if x.step(ctx.t0 + 2 * ctx.h, ctx.h) == 0:
        ctx.error(rule, f"{ctx.fn('DoStep')} in state Terminated returned OK")
    x.free()
    x = ctx.fresh("seq3", steps=2)
    x.terminate()
    again = x.f("EnterInitializationMode")(x.c) if ctx.version == 2 else x.enter_init()
    if again == 0:  # (FMI 2.0: the call itself, not fmi2SetupExperiment before it)
        ctx.error(rule, f"{ctx.fn('EnterInitializationMode')} in state Terminated returned OK")
    x.free()


