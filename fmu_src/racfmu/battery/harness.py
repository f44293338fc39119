"""The battery's harness: each check in a child process of its own, time limits, the
output cap; ``python -m racfmu.battery`` is that child.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from racfmu.battery.host import fmu_members
from racfmu.battery.instance import RULES, BatteryError, CheckResult, Context, Finding, Instance
from racfmu.battery.leak import check_leak
from racfmu.battery.model_exchange import (
    check_directional,
    check_me_derivatives,
    check_me_sequence,
)
from racfmu.battery.reset import check_reset, check_reuse
from racfmu.battery.sequence import check_sequence
from racfmu.battery.state import check_foreign_state, check_state
from racfmu.battery.timeline import check_time
from racfmu.battery.values import check_getters, check_nonfinite, check_references
from racfmu.errors import ArchiveError, RacfmuError

#: Seconds a check may take.
CHECK_TIMEOUT = 300.0
#: Seconds one FMI call may take before it counts as a hang of the FMU (--call-timeout).
CALL_TIMEOUT = 10.0
#: Bytes of an FMU's own output (stdout and stderr) kept per check: the last ones.
OUTPUT_CAP = 64 * 1024

CHECKS: dict[str, Callable[[Context], None]] = {
    "reuse": check_reuse, "reset": check_reset, "state": check_state,
    "sequence": check_sequence, "time": check_time, "nonfinite": check_nonfinite,
    "references": check_references, "getters": check_getters,
    "foreign-state": check_foreign_state,
    "leak": check_leak,
}
#: The Model Exchange checks (on an FMU with a ModelExchange interface), the leak check in
#: Model Exchange, and the directional derivatives (in Model Exchange where the FMU has it,
#: else in co-simulation; on an FMU that declares them).
ME_CHECKS: dict[str, Callable[[Context], None]] = {
    "me-sequence": check_me_sequence, "me-derivatives": check_me_derivatives,
    "me-state": check_state, "me-reset": check_reset, "me-leak": check_leak,
}
PARTIALS: dict[str, Callable[[Context], None]] = {"directional": check_directional}
#: Every check, by name.
ALL_CHECKS = {**CHECKS, **ME_CHECKS, **PARTIALS}
#: The interfaces' names as the reports write them.
CS, ME = "co-simulation", "model exchange"


def _in_me(name: str, fmu: Path) -> bool:
    """Whether check ``name`` uses the FMU's Model Exchange interface."""
    if name in ME_CHECKS or name == "me-instantiate":
        return True
    if name in PARTIALS:
        from fmpy import read_model_description

        return read_model_description(str(fmu)).modelExchange is not None
    return False


# ---------------------------------------------------------------- the harness
def _child(name: str, fmu: Path, result: Path, where: Path, work: Path) -> None:
    """Run one check in this (child) process and write its CheckResult to ``result``;
    ``work`` is a folder of the parent's, which removes it whatever happens here.
    """
    import time

    t0 = time.perf_counter()
    ctx = Context(fmu, work, name, where, me=_in_me(name, fmu))
    try:
        ALL_CHECKS[name](ctx)
    except BatteryError as exc:
        ctx.result.findings.append(Finding(fmu.name, name, "battery", str(exc)))
    except Exception as exc:  # noqa: BLE001 - the battery's own failure, not the FMU's
        ctx.result.findings.append(Finding(fmu.name, name, "battery",
                                           f"battery error: {type(exc).__name__}: {exc}"))
    ctx.result.seconds = time.perf_counter() - t0
    result.write_text(json.dumps(asdict(ctx.result)))
    if ctx.abandoned:  # (a call that never returned: no unloading after it)
        sys.stdout.flush()
        os._exit(0)


def _instantiate_once(fmu: Path, work: Path, where: Path | None = None, me: bool = False
                      ) -> str | None:
    """None if the FMU instantiates and initializes with its defaults (in Model Exchange
    with ``me``: and enters continuous-time mode), else why not.
    """
    ctx = Context(fmu, work, "me-instantiate" if me else "instantiate", where, me=me)
    try:
        if me:
            x = Instance(ctx, "battery")
            x.instantiate()
            x.me_init()
        else:
            x = ctx.fresh("battery")
    except BatteryError as exc:
        return str(exc)
    x.terminate()
    x.free()
    return None


def _tail(path: Path, cap: int = OUTPUT_CAP) -> str:
    """The last ``cap`` bytes of the output file ``path``, saying how much there was."""
    size = path.stat().st_size if path.is_file() else 0
    with open(path, "rb") if size else open(os.devnull, "rb") as f:
        if size > cap:
            f.seek(size - cap)
        text = f.read(cap).decode(errors="replace")
    if size > cap:
        text = f"[{size} bytes of output: the last {cap} kept]\n" + text
    return text


def _last_call(where: Path) -> str:
    call = where.read_text(errors="replace").strip() if where.is_file() else ""
    return call or "no FMI call yet"


def run_check(fmu: Path, name: str, timeout: float = CHECK_TIMEOUT,
              call_timeout: float | None = None) -> CheckResult:
    """One check of ``fmu`` in a child process of its own.

    The child's output goes to a file, of which the last :data:`OUTPUT_CAP` bytes are
    kept; its folders are the parent's, removed whatever the child did. An FMI call that
    takes more than ``call_timeout`` s (default :data:`CALL_TIMEOUT`, or
    ``RACFMU_CALL_TIMEOUT``) is a hang of the FMU; a check that takes more than
    ``timeout`` s is not evaluated. A child that ends without its result (a crash, an
    exit or an abort in the FMU) is the FMU's error, naming the call it was in.
    """
    import time

    if call_timeout is None:
        call_timeout = float(os.environ.get("RACFMU_CALL_TIMEOUT", CALL_TIMEOUT))
    iface = ME if _in_me(name, fmu) else CS
    with tempfile.TemporaryDirectory(prefix="racfmu_battery_run_") as tmp:
        result, where = Path(tmp) / "result.json", Path(tmp) / "where"
        work, log = Path(tmp) / "work", Path(tmp) / "output.log"
        work.mkdir()
        cmd = [sys.executable, "-m", "racfmu.battery", name, str(fmu), str(result),
               str(where), str(work)]
        t0 = time.monotonic()
        hang: str | None = None
        with open(log, "wb") as out_file:
            proc = subprocess.Popen(cmd, stdout=out_file, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)
            while proc.poll() is None:
                time.sleep(0.05)
                now = time.monotonic()
                busy = where.is_file() and where.read_bytes().strip() != b""
                since = time.time() - where.stat().st_mtime if busy else None
                if since is not None and since > call_timeout:
                    hang = f"no answer within {call_timeout:g} s (in {_last_call(where)})"
                elif now - t0 > timeout:
                    hang = "battery"
                if hang:
                    proc.kill()
                    proc.wait()
                    break
        output = _tail(log)
        if hang == "battery":
            out = CheckResult(fmu.name, name, output=output, interface=iface)
            out.findings.append(Finding(fmu.name, name, "battery",
                                        f"no answer within {timeout:g} s (in "
                                        f"{_last_call(where)})"))
            return out
        if hang:
            out = CheckResult(fmu.name, name, output=output, interface=iface)
            out.findings.append(Finding(fmu.name, name, "error", f"{hang}: the FMU hangs",
                                        "a call must return a status"))
            return out
        code = proc.returncode
        if result.is_file():
            data = json.loads(result.read_text())
            data["findings"] = [Finding(**f) for f in data["findings"]]
            out = CheckResult(**{**data, "output": output})
            if code < 0:  # (after the result: while unloading)
                out.findings.append(Finding(fmu.name, name, "error",
                                            f"crashed the host while unloading: signal "
                                            f"{-code}", RULES[2]["instance"]))
            return out
        out = CheckResult(fmu.name, name, output=output, interface=iface)
        call = _last_call(where)
        if code < 0:
            out.findings.append(Finding(fmu.name, name, "error",
                                        f"crashed the host: signal {-code} (in {call})",
                                        "a call must return a status"))
        elif "Traceback (most recent call last)" not in output:
            out.findings.append(Finding(fmu.name, name, "error",
                                        f"ended the host process with exit status {code} "
                                        f"(in {call})", "a call must return a status"))
        else:
            tail = (output.strip().splitlines() or [f"exit {code}"])[-1]
            out.findings.append(Finding(fmu.name, name, "battery",
                                        f"battery error: the check could not run: "
                                        f"{tail[:300]}"))
        return out



def run_battery(fmu: Path, checks: list[str] | None = None,
                timeout: float = CHECK_TIMEOUT) -> list[CheckResult]:
    """The battery on ``fmu``: one result per check (an FMU that cannot be checked: one
    result ``instantiate`` saying why).
    """
    from fmpy import read_model_description

    fmu = Path(fmu).resolve()
    try:
        md = read_model_description(str(fmu))
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain exceptions for bad files
        first = " ".join(str(exc).strip().splitlines()[:2])[:300]
        return [CheckResult(fmu.name, "read", [Finding(fmu.name, "read", "error",
                                                       f"not a readable FMU: {first}",
                                                       "FMI modelDescription.xml schema")])]
    if md.fmiVersion not in ("2.0",) and not md.fmiVersion.startswith("3."):
        return [CheckResult(fmu.name, "read", [Finding(
            fmu.name, "read", "warning", f"FMI {md.fmiVersion}: not checked (the battery "
            "checks FMI 2.0 and 3.0)")])]
    import zipfile



    try:
        with zipfile.ZipFile(fmu) as z:
            fmu_members(z, fmu.name)
    except ArchiveError as exc:  # a member that leaves the folder or an archive too large
        return [CheckResult(fmu.name, "read", [Finding(
            fmu.name, "read", "error", str(exc), "FMI 2.0 and 3.0, FMU Distribution (a zip "
            "archive whose members lie inside the FMU's folder)")])]
    interfaces = [i for i, have in ((CS, md.coSimulation), (ME, md.modelExchange)) if have]
    if not interfaces:
        return [CheckResult(fmu.name, "read", [Finding(
            fmu.name, "read", "warning", "neither co-simulation nor Model Exchange: not "
            "checked (the battery checks those two interfaces)")])]
    wanted = checks or list(ALL_CHECKS)
    out: list[CheckResult] = []
    for iface in interfaces:
        names = [n for n in wanted if n in (CHECKS if iface == CS else ME_CHECKS)]
        # (the directional derivatives once: in Model Exchange where the FMU has it)
        if iface == interfaces[-1]:
            names += [n for n in wanted if n in PARTIALS]
        if not names:
            continue
        first = run_check(fmu, "instantiate" if iface == CS else "me-instantiate", timeout)
        if first.findings:
            out.append(first)
            continue
        out += [run_check(fmu, name, timeout) for name in names]
    return out


def child_main(argv: list[str]) -> None:
    """The child process of :func:`run_check` (``python -m racfmu.battery CHECK FMU RESULT
    WHERE WORK``): one check, its result written to RESULT.
    """
    name, fmu, result, where, work = argv[0], *map(Path, argv[1:5])
    if name in ("instantiate", "me-instantiate"):
        me = name == "me-instantiate"
        why = _instantiate_once(fmu, work, where, me=me)
        res = CheckResult(fmu.name, name, interface=ME if me else CS)
        if why is not None:
            res.findings.append(Finding(res.fmu, name, "error", why,
                                        "the FMU must instantiate and initialize with "
                                        "the defaults of its modelDescription.xml"))
        result.write_text(json.dumps(asdict(res)))
    else:
        _child(name, fmu, result, where, work)


def battery_command(fmus: list[str], checks: str | None = None, *,
                    junit: str | None = None, json_file: str | None = None,
                    verbose: bool = False, strict: bool = False,
                    leak_limit: float | None = None,
                    call_timeout: float | None = None) -> tuple[list[str], int]:
    """``racfmu check --battery FMU ...``: the battery on each FMU, the reports written
    (JUnit, JSON), and the text report's lines; the exit status is 1 for an error (or a
    warning, ``strict``) or a check the battery could not carry out, else 0.

    ``checks`` is a comma-separated subset of :data:`CHECKS`; ``leak_limit`` and
    ``call_timeout`` reach the checks' child processes (``RACFMU_LEAK_LIMIT``,
    ``RACFMU_CALL_TIMEOUT``).

    Raises
    ------
    RacfmuError
        An unknown check, a missing FMU, a report in a missing folder (before any check).
    """
    from racfmu.battery.report import failed, text_lines, write_json, write_junit

    names = checks.split(",") if checks else list(ALL_CHECKS)
    unknown = [n for n in names if n not in ALL_CHECKS]
    if unknown:
        raise RacfmuError(f"--checks: unknown check {unknown[0]}: expected some of "
                          f"{', '.join(ALL_CHECKS)}")
    for f in fmus:
        if not Path(f).is_file():
            raise RacfmuError(f"{f}: FMU file not found")
    for opt, dest in (("--junit", junit), ("--json", json_file)):
        if dest is not None and not Path(dest).parent.is_dir():
            raise RacfmuError(f"{opt}: folder {Path(dest).parent} does not exist")
    if leak_limit is not None:
        os.environ["RACFMU_LEAK_LIMIT"] = repr(leak_limit)
    if call_timeout is not None:
        os.environ["RACFMU_CALL_TIMEOUT"] = repr(call_timeout)
    results = [r for f in fmus for r in run_battery(Path(f), names)]
    if junit:
        write_junit(results, Path(junit))
    if json_file:
        write_json(results, Path(json_file))
    return (text_lines(results, len(fmus), verbose),
            1 if failed(results, strict) else 0)
