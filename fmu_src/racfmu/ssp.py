"""SSP 1.0 files: the system structure (SSD), parameter sets (SSV) and the archive.

The one reader of ssp/ data: the master (racfmu.cosim), the build and the checks use it.
Every malformed value is a one-line :class:`SSPError` naming the file, element and attribute.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from racfmu.battery.host import fmu_members, member_path, read_member
from racfmu.errors import ArchiveError

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}



class SSPError(ArchiveError):
    """An SSP archive, SSD or SSV is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class Component:
    """One component of an SSD: its name, its FMU (a member of the SSP), its connectors
    and the parameter sets bound to it.
    """

    name: str
    source: str
    connectors: dict[str, str]  # name -> kind
    bindings: tuple[str, ...]
    #: SSP 1.0's ``implementation``: which interface of the FMU the master uses
    #: (``any``: co-simulation, as our masters choose)
    implementation: str = "any"


@dataclass(frozen=True)
class SystemDescription:
    """The parts of an SSD the runner uses."""

    name: str
    components: dict[str, Component]
    connections: tuple[tuple[str, str, str, str], ...]  # (start el, start conn, end el, end conn)
    start_time: float
    stop_time: float | None
    step_size: float | None


#: The values of a component's ``implementation`` attribute (SSP 1.0).
IMPLEMENTATIONS = ("any", "CoSimulation", "ModelExchange", "ScheduledExecution")


def _number(text: str | None, kind: type, where: str) -> Any:
    """A number of an SSD/SSV attribute, or a one-line SSPError naming it."""
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise SSPError(f"{where}: expected {'a' if kind is float else 'an'} "
                         f"{'Real' if kind is float else 'Integer'} number, got {text!r}"
                         ) from None
    if kind is float and not math.isfinite(v):
        raise SSPError(f"{where}: expected a finite number, got {text!r}")
    return v


def read_ssd(text: bytes) -> SystemDescription:
    """Parse SystemStructure.ssd (flat system, SSP 1.0)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise SSPError(f"SystemStructure.ssd: malformed XML ({exc})") from None
    system = root.find("ssd:System", NS)
    if system is None:
        raise SSPError("SystemStructure.ssd: no ssd:System element")
    comps = {}
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        connectors = {
            k.get("name"): k.get("kind") for k in c.findall("ssd:Connectors/ssd:Connector", NS)
        }
        name = c.get("name") or ""
        if not name.isidentifier():
            raise SSPError(f"SystemStructure.ssd: component name: expected a plain name "
                             f"(letters, digits, _), got {name!r}")
        bindings = tuple(member_path(b.get("source"), f"SystemStructure.ssd: {name}: binding",
                                   "the SSP", SSPError)
                         for b in c.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS))
        source = member_path(c.get("source"), f"SystemStructure.ssd: {name}: source",
                             "the SSP", SSPError)
        impl = c.get("implementation", "any")
        if impl not in IMPLEMENTATIONS:
            raise SSPError(f"SystemStructure.ssd: {name}: implementation: expected one of "
                           f"{', '.join(IMPLEMENTATIONS)}, got {impl!r}")
        comps[name] = Component(name, source, connectors, bindings, impl)
    conns = tuple(
        (k.get("startElement"), k.get("startConnector"), k.get("endElement"), k.get("endConnector"))
        for k in system.findall("ssd:Connections/ssd:Connection", NS)
    )
    de = root.find("ssd:DefaultExperiment", NS)
    where = "SystemStructure.ssd: DefaultExperiment"
    start = _number(de.get("startTime", "0"), float, f"{where} startTime") if de is not None \
        else 0.0
    stop = _number(de.get("stopTime"), float, f"{where} stopTime") \
        if de is not None and de.get("stopTime") is not None else None
    if stop is not None and not stop > start:
        raise SSPError(f"{where} stopTime: expected > startTime = {start:g}, got {stop:g}")
    step = None
    if de is not None:
        for el in de.iter():
            if el.tag.endswith("FixedStepAlgorithm") and el.get("baseStepSize") is not None:
                step = _number(el.get("baseStepSize"), float, f"{where} baseStepSize")
                if not step > 0:
                    raise SSPError(f"{where} baseStepSize: expected > 0, got {step:g}")
    return SystemDescription(system.get("name"), comps, conns, start, stop, step)


def read_ssv(text: bytes, where: str) -> dict[str, Any]:
    """Parameters of an SSP 1.0 parameter set: name -> value (float, int or bool)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise SSPError(f"{where}: malformed XML ({exc})") from None
    out: dict[str, Any] = {}
    for p in root.findall("ssv:Parameters/ssv:Parameter", NS):
        for child in p:
            tag = child.tag.split("}")[-1]
            v = child.get("value")
            at = f"{where}: parameter {p.get('name')}"
            if tag == "Real":
                out[p.get("name")] = _number(v, float, at)
            elif tag == "Integer":
                out[p.get("name")] = _number(v, int, at)
            elif tag == "Boolean":
                if v not in ("true", "false", "1", "0"):
                    raise SSPError(f"{at}: expected true or false, got {v!r}")
                out[p.get("name")] = v in ("true", "1")
    return out


class _Members(Mapping[str, bytes]):
    """The members of a zip archive by name, each read from the file when asked for."""

    def __init__(self, path: Path, names: list[str]) -> None:
        self.path, self.names = path, names

    def __getitem__(self, name: str) -> bytes:
        if name not in self.names:
            raise KeyError(name)
        with zipfile.ZipFile(self.path) as z:
            return read_member(z, name, str(self.path), error=SSPError)

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


class SSPArchive:
    """An extracted ClosedLoop.ssp: its SSD, FMUs and parameter sets."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise SSPError(f"{self.path}: SSP file not found")
        try:
            with zipfile.ZipFile(self.path) as z:
                names = z.namelist()
        except zipfile.BadZipFile:
            raise SSPError(f"{self.path}: not a valid SSP (zip) archive") from None
        self.files = _Members(self.path, names)  # each member read when used
        if "SystemStructure.ssd" not in self.files:
            raise SSPError(f"{self.path}: SystemStructure.ssd missing from the archive")
        self.ssd = read_ssd(self.files["SystemStructure.ssd"])
        for c in self.ssd.components.values():
            if c.source not in self.files:
                raise SSPError(f"{self.path}: component {c.name}: {c.source} not in the archive")

    def fmu_guids(self) -> dict[str, str]:
        """Component -> its FMU's guid (FMI 2.0) or instantiationToken (FMI 3.0), each FMU's
        members checked as :func:`extract_fmu` will check them (a campaign refuses a bad FMU
        at once, not in every case).
        """
        import io

        out = {}
        for c in self.ssd.components.values():
            where = f"{self.path}: {c.source}"
            try:
                with zipfile.ZipFile(io.BytesIO(self.files[c.source])) as z:
                    fmu_members(z, where)
                    root = ET.fromstring(read_member(z, "modelDescription.xml", where,
                                                     error=SSPError))
            except (zipfile.BadZipFile, KeyError, ET.ParseError) as exc:
                raise SSPError(f"{where}: no readable modelDescription.xml ({exc})") from None
            out[c.name] = root.get("guid") or root.get("instantiationToken") or ""
        return out

    def content_digest(self) -> str:
        """SHA-256 of what the archive holds, not of how it was zipped: every member's name
        and CRC-32, and inside each FMU every member's name and CRC-32 (a rebuild with the
        same content, other timestamps, has the same digest).
        """
        import hashlib
        import io

        h = hashlib.sha256()
        with zipfile.ZipFile(self.path) as z:
            for info in sorted(z.infolist(), key=lambda i: i.filename):
                if not info.filename.endswith(".fmu"):  # (an FMU's bytes hold timestamps)
                    h.update(f"{info.filename}:{info.CRC}\n".encode())
                else:
                    h.update(f"{info.filename}\n".encode())
                    with zipfile.ZipFile(io.BytesIO(self.files[info.filename])) as f:
                        for inner in sorted(f.infolist(), key=lambda i: i.filename):
                            h.update(f"  {inner.filename}:{inner.CRC}\n".encode())
        return h.hexdigest()

    def scenarios(self) -> list[str]:
        """Scenario ids: every ``resources/<id>.<component>.ssv`` in the archive."""
        ids = set()
        for name in self.files:
            if name.startswith("resources/") and name.endswith(".ssv"):
                stem = name[len("resources/"):-len(".ssv")]
                sid, _, comp = stem.rpartition(".")
                if comp in self.ssd.components:
                    ids.add(sid)
        return sorted(ids)

    def parameters(self, scenario: str | None) -> dict[str, dict[str, Any]]:
        """Parameters per component: the SSD's own bindings, or a scenario's set."""
        out: dict[str, dict[str, Any]] = {c: {} for c in self.ssd.components}
        if scenario is None:
            for c in self.ssd.components.values():
                for src in c.bindings:
                    out[c.name].update(read_ssv(self.files[src], src))
            return out
        if scenario not in self.scenarios():
            raise SSPError(
                f"unknown scenario '{scenario}': expected one of {', '.join(self.scenarios())}"
            )
        for c in self.ssd.components:
            src = f"resources/{scenario}.{c}.ssv"
            if src in self.files:
                out[c].update(read_ssv(self.files[src], src))
        return out




def default_experiment(ssd_path: str | Path) -> tuple[float, float, float]:
    """(start, stop, step) of an SSD file's DefaultExperiment and its fixed step.

    The one source of the default run (0-120 s at 1 ms for ClosedLoop): the FMUs'
    DefaultExperiment, ClosedLoop.fmu and the study read it from here.

    Raises
    ------
    SSPError
        The SSD has no DefaultExperiment stop time or no fixed step size.
    """
    ssd = read_ssd(Path(ssd_path).read_bytes())
    if ssd.stop_time is None or ssd.step_size is None:
        raise SSPError(f"{ssd_path}: expected a DefaultExperiment with stopTime and a fixed "
                       "step size, got none")
    return ssd.start_time, ssd.stop_time, ssd.step_size


def scenario_ids() -> list[str]:
    """The scenario ids of the shipped parameter sets (ssp/resources/<id>.<component>.ssv)."""
    from racfmu.model import data_dir

    return sorted({f.name.rsplit(".", 2)[0] for f in (data_dir("ssp") / "resources").glob(
        "*.ssv")})
