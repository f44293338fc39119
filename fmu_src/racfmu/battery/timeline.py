"""The communication-point check: steps that leave the time line, a NaN step size."""

from __future__ import annotations

import math

from racfmu.battery.instance import Context

#: Seconds a doStep with a NaN step size may take before it counts as a hang.
NAN_STEP_TIMEOUT = 5.0


def check_time(ctx: Context) -> None:
    """A skipped or repeated communication point, a step size <= 0: not OK (errors); a NaN
    step size: not OK and no hang (advice: the standard asks the master for h > 0).
    """
    import threading

    t1 = ctx.t0 + ctx.h
    cases = [(t1 + 5 * ctx.h, ctx.h, f"at t = {t1 + 5 * ctx.h:g} after a step to t = {t1:g} "
              "(a skipped point)"),
             (ctx.t0, ctx.h, f"repeating t = {ctx.t0:g} (no state restored)"),
             *((t1, h, f"with step size {h:g}") for h in (0.0, -ctx.h))]
    for i, (t, h, what) in enumerate(cases):
        x = ctx.fresh(f"time{i}", steps=1)
        if x.step(t, h) == 0:
            ctx.error("step", f"{ctx.fn('DoStep')} {what} returned OK")
        x.free()
    x = ctx.fresh("time-nan", steps=1)
    box: list[int] = []
    th = threading.Thread(target=lambda: box.append(x.step(t1, math.nan)), daemon=True)
    th.start()
    th.join(NAN_STEP_TIMEOUT)
    if th.is_alive():  # (the instance is left to the process's exit)
        ctx.warning(f"{ctx.fn('DoStep')} with step size nan did not return within "
                    f"{NAN_STEP_TIMEOUT:g} s (a test h <= 0 lets NaN through)")
        ctx.abandoned = True
        return
    if box and box[0] == 0:
        ctx.warning(f"{ctx.fn('DoStep')} with step size nan returned OK")
    x.free()


