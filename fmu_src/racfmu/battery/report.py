"""The battery's report formats: text lines, JUnit XML, JSON."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from racfmu.battery.instance import CheckResult, Finding


def findings_of(results: list[CheckResult]) -> list[Finding]:
    """Every finding of some results, in order."""
    return [f for r in results for f in r.findings]


def write_junit(results: list[CheckResult], path: Path) -> None:
    """JUnit XML: a testsuite per FMU, a testcase per check; errors are failures, battery
    errors are errors, warnings and measurements are properties and system-out.
    """
    from xml.etree import ElementTree as ET

    suites = ET.Element("testsuites", name="racfmu check --battery")
    by_fmu: dict[str, list[CheckResult]] = {}
    for r in results:
        by_fmu.setdefault(r.fmu, []).append(r)
    for fmu, rs in by_fmu.items():
        fails = sum(any(f.level == "error" for f in r.findings) for r in rs)
        errs = sum(any(f.level == "battery" for f in r.findings) for r in rs)
        suite = ET.SubElement(suites, "testsuite", name=fmu, tests=str(len(rs)),
                              failures=str(fails), errors=str(errs),
                              time=f"{sum(r.seconds for r in rs):.3f}")
        sprops = ET.SubElement(suite, "properties")
        for iface in dict.fromkeys(r.interface for r in rs if r.check != "read"):
            ET.SubElement(sprops, "property", name="interface", value=iface)
        for r in rs:
            case = ET.SubElement(suite, "testcase", classname=fmu, name=r.check,
                                 time=f"{r.seconds:.3f}")
            props = ET.SubElement(case, "properties")
            ET.SubElement(props, "property", name="interface", value=r.interface)
            for k, v in r.measured.items():
                ET.SubElement(props, "property", name=k, value=str(v))
            for f in r.findings:
                if f.level == "warning":
                    ET.SubElement(props, "property", name="warning", value=f.message)
            errors = [f for f in r.findings if f.level == "error"]
            if errors:
                el = ET.SubElement(case, "failure", message=errors[0].message,
                                   type=errors[0].rule or "error")
                el.text = "\n".join(f.line() for f in errors)
            battery = [f for f in r.findings if f.level == "battery"]
            if battery:
                el = ET.SubElement(case, "error", message=battery[0].message, type="battery")
                el.text = "\n".join(f.line() for f in battery)
            warnings = [f.line() for f in r.findings if f.level == "warning"]
            if warnings or r.output:
                ET.SubElement(case, "system-out").text = "\n".join(
                    warnings + ([r.output] if r.output else []))
    ET.indent(suites)
    path.write_text(ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n")


def write_json(results: list[CheckResult], path: Path) -> None:
    """Every result as JSON (a list of {fmu, check, findings, measured, output, seconds,
    interface}).
    """
    path.write_text(json.dumps([asdict(r) for r in results], indent=1) + "\n")



def counts(results: list[CheckResult]) -> dict[str, int]:
    """The number of findings per level (error, warning, battery)."""
    found = findings_of(results)
    return {lv: sum(x.level == lv for x in found) for lv in ("error", "warning", "battery")}


def interfaces_checked(results: list[CheckResult]) -> dict[str, dict[str, int]]:
    """Per FMU, the interfaces its results checked and how many checks each."""
    out: dict[str, dict[str, int]] = {}
    for r in results:
        if r.check != "read":
            per = out.setdefault(r.fmu, {})
            per[r.interface] = per.get(r.interface, 0) + 1
    return out


def interfaces_line(fmu: str, per: dict[str, int]) -> str:
    """``BouncingBall.fmu: checked co-simulation (10 checks), model exchange (6 checks)``."""
    return f"{fmu}: checked " + ", ".join(f"{i} ({n} check{'s' if n != 1 else ''})"
                                          for i, n in per.items())


def text_lines(results: list[CheckResult], n_fmus: int, verbose: bool = False) -> list[str]:
    """The text report: the interfaces checked of each FMU, one line per finding, the FMUs'
    own output with ``verbose``, and a last line with the counts.
    """
    lines = [interfaces_line(f, per) for f, per in interfaces_checked(results).items()]
    lines += [x.line() for x in findings_of(results)]
    if verbose:
        lines += [f"--- {r.fmu}: {r.check}: the FMU's output\n{r.output}"
                  for r in results if r.output.strip()]
    n = counts(results)
    lines.append(f"racfmu check --battery: {n['error']} error(s), {n['warning']} warning(s), "
                 f"{n['battery']} check(s) not evaluated in {n_fmus} FMU(s), "
                 f"{len(results)} checks")
    return lines


def failed(results: list[CheckResult], strict: bool = False) -> bool:
    """An error, or a check not evaluated (or, ``strict``, a warning) among ``results``."""
    n = counts(results)
    return bool(n["error"] + n["battery"] + (n["warning"] if strict else 0))
