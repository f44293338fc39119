"""The re-use check (three runs from fresh extraction folders) and the reset check."""

from __future__ import annotations

import shutil

from racfmu.battery.instance import STEPS, BatteryError, Context, Instance, continuation


def check_reuse(ctx: Context) -> None:
    """Three runs, each from a new extraction folder, the earlier folders deleted."""
    runs = []
    for i in range(3):
        d = ctx.work / f"reuse{i}"
        shutil.copytree(ctx.unzip, d)
        x = Instance(ctx, f"reuse{i}", unzip=d)
        x.instantiate()
        x.init()
        runs.append(x.run(STEPS))
        x.terminate()
        x.free()
        shutil.rmtree(d, ignore_errors=True)
    for i in (1, 2):
        if runs[i] != runs[0]:
            ctx.error("instance", f"run {i + 1} differs from run 1 (a new instance from a new "
                      "extraction folder, the earlier one deleted)")



def check_reset(ctx: Context) -> None:
    """fmi*Reset, then the same run again: the same results (in Model Exchange: the
    battery's RK4 run, initialized into continuous-time mode again).
    """
    x = ctx.fresh("reset")
    first = x.run(STEPS)
    st = x.reset()
    if st > 1:
        ctx.error("reset", f"{ctx.fn('Reset')} after a run returned status {st}")
        x.free()
        return
    # after fmi*Reset the FMU is in the state that instantiation leaves (FMI 2.0 section
    # 2.1.6): a call the standard allows there that the FMU refuses is the FMU's error
    try:
        x.start()
    except BatteryError as exc:
        calls = (f"{ctx.fn('SetupExperiment')} / {ctx.fn('EnterInitializationMode')}"
                 if ctx.version == 2 else ctx.fn("EnterInitializationMode"))
        ctx.error("reset", f"after {ctx.fn('Reset')} returned OK, the FMU refused {calls} "
                  f"and {ctx.fn('ExitInitializationMode')}, which the standard allows in the "
                  f"state instantiation leaves ({exc})")
        x.free()
        return
    again = continuation(ctx, x, "reset", ctx.fn("Reset"), STEPS, 0)
    if again is not None and again != first:
        ctx.error("reset", f"the run after {ctx.fn('Reset')} differs from the first")
    x.terminate()
    x.free()


