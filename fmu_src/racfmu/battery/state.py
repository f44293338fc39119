"""The FMU state checks: get/set/serialize round trips, foreign and garbage states."""

from __future__ import annotations

from racfmu.battery.instance import Context, continuation


def check_state(ctx: Context) -> None:
    """get/set FMU state and serialize/deserialize round trips give the same continuation
    (in Model Exchange: of the battery's RK4 run).
    """
    cs = ctx.md.modelExchange if ctx.me else ctx.md.coSimulation
    if not cs.canGetAndSetFMUstate:
        ctx.result.measured["skipped"] = "canGetAndSetFMUstate is false"
        return
    x = ctx.fresh("state", steps=5)
    set_fn = ctx.fn("Set" + x._S())
    st, state = x.get_state()
    if st > 1:
        ctx.error("state", f"{ctx.fn('Get' + x._S())} returned status {st} although "
                  "canGetAndSetFMUstate is true")
        x.free()
        return
    a = x.run(10, 5)
    if x.set_state(state) > 1:
        ctx.error("state", f"{set_fn} of its own state returned an error")
        x.free()
        return
    b = continuation(ctx, x, "state", set_fn, 10, 5)
    if b is None:
        x.free()
        return
    if b != a:
        ctx.error("state", f"the continuation after {set_fn} differs")
    if cs.canSerializeFMUstate:
        st, data = x.serialize(state)
        st2, back = x.deserialize(data) if st <= 1 else (st, None)
        if st > 1 or st2 > 1 or back is None:
            ctx.error("state", f"serializing its own state returned status {max(st, st2)} "
                      "although canSerializeFMUstate is true")
        else:
            x.set_state(back)
            c = continuation(ctx, x, "state", "a serialize round trip", 10, 5)
            if c is not None and c != a:
                ctx.error("state", "the continuation after a serialize round trip differs")
            x.free_state(back)
    x.free_state(state)
    x.terminate()
    x.free()




def check_foreign_state(ctx: Context) -> None:
    """Garbage serialized states (advice) and another instance's state (its continuation
    must be that instance's).
    """
    cs = ctx.md.coSimulation
    if not cs.canGetAndSetFMUstate:
        ctx.result.measured["skipped"] = "canGetAndSetFMUstate is false"
        return
    if cs.canSerializeFMUstate:
        x = ctx.fresh("foreign0", steps=2)
        st, mine = x.get_state()
        st2, good = x.serialize(mine) if st <= 1 else (st, b"")
        x.free_state(mine)
        x.free()
        for i, (what, data) in enumerate((("random bytes", bytes(range(256)) * 4),
                                          ("empty", b""),
                                          ("a truncated state", good[: len(good) // 2]))):
            if what == "a truncated state" and st2 > 1:
                continue
            x = ctx.fresh(f"foreign{i + 1}", steps=2)
            if x.deserialize(data)[0] == 0:
                fn = "DeSerializeFMUstate" if ctx.version == 2 else "DeserializeFMUState"
                ctx.warning(f"{ctx.fn(fn)} of {what} ({len(data)} bytes) returned OK (a "
                            "checksum or a size check would refuse it)")
            x.free()
    a = ctx.fresh("foreign-a", steps=2)
    b = ctx.fresh("foreign-b")
    st, theirs = b.get_state()
    if st <= 1 and a.set_state(theirs) == 0:
        # a state is defined per instance; taking another's is lenient, not wrong, as long
        # as the continuation is that instance's
        mine = continuation(ctx, a, "state", "taking another instance's state", 3, 0)
        b.set_state(theirs)
        if mine is not None and mine != b.run(3, 0):
            ctx.error("state", "a state of another instance was accepted but the "
                      "continuation differs from that instance's")
    if st <= 1:
        b.free_state(theirs)
    a.free()
    b.free()


