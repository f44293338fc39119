"""The modelDescription.xml of every FMU we build, from its interface table, in one place.

Both families write it here: the Python FMUs (:mod:`racfmu.export.pythonfmus`, whose
pythonfmu-written description is checked against the table and then replaced) and the
native FMUs (:mod:`racfmu.export.native`, FMI 2.0 and 3.0). Names, value references,
causality, variability, units with display units, starts (shortest exact repr), declared
ranges and output dependencies all come from :class:`racfmu.fmi.interface.Interface`, so
the two families declare the same interface by construction.
"""

from __future__ import annotations

import hashlib
import math
import uuid
from xml.etree import ElementTree as ET

from racfmu import __version__
from racfmu.errors import RacfmuError
from racfmu.export.toolchain import FMU_OPTIONS
from racfmu.fmi import interface
from racfmu.fmi.interface import Interface, unit_dims

#: The FMU families: ``python`` (pythonfmu 0.7.0 under our shim) and ``native`` (C).
FAMILIES = ("python", "native")

#: The display unit and its factor of each SI unit we declare.
DISPLAY_UNITS = {"rad": ("deg", 180.0 / math.pi), "rad/s": ("deg/s", 180.0 / math.pi)}


def unit_definitions(units: set[str]) -> ET.Element:
    """``<UnitDefinitions>`` of ``units``: base units (rad, s) and display units (deg)."""
    root = ET.Element("UnitDefinitions")
    for name in sorted(units):
        u = ET.SubElement(root, "Unit", name=name)
        rad, s = unit_dims(name)
        base = {}
        if rad:
            base["rad"] = str(rad)
        if s:
            base["s"] = str(s)
        ET.SubElement(u, "BaseUnit", base)
        if name in DISPLAY_UNITS:
            disp, factor = DISPLAY_UNITS[name]
            ET.SubElement(u, "DisplayUnit", name=disp, factor=repr(factor))
    return root


def xml_double(x: float) -> str:
    """``x`` as an xs:double: the shortest exact repr, or INF / -INF."""
    x = float(x)
    if math.isinf(x):
        return "INF" if x > 0 else "-INF"
    return repr(x)


def _fmi3_type(v: interface.Var) -> str:
    return {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}[v.type]


def model_description(iface: Interface, version: int, guid: str, *, family: str,
                      experiment: tuple[float, float, float] | None,
                      sources: list[str] | tuple[str, ...] = ()) -> bytes:
    """The modelDescription.xml of one FMU from its interface table.

    Parameters
    ----------
    iface : Interface
        The FMU's table (:func:`racfmu.fmi.interface.of_model`).
    version : int
        2 (FMI 2.0) or 3 (FMI 3.0; the native family only).
    guid : str
        The guid (FMI 2.0) or instantiationToken (FMI 3.0).
    family : {"python", "native"}
        ``python``: pythonfmu's binary under our shim, which needs a Python at run time
        (``needsExecutionTool``); ``native``: C, with its ``sources``.
    experiment : (start, stop, step) or None
        The DefaultExperiment (the SSD's), in s.
    sources : sequence of str
        The C files of a native FMU (FMI 2.0 ``SourceFiles``).

    Raises
    ------
    RacfmuError
        An unknown family, or FMI 3.0 asked of the python family.
    """
    if family not in FAMILIES or (family == "python" and version != 2):
        raise RacfmuError(f"model_description: family/version: expected python/2, native/2 "
                          f"or native/3, got {family}/{version}")
    iface = iface.for_family(family)
    # Model Exchange beside co-simulation where the table has continuous states (the native
    # plant), with directional derivatives on both interfaces (FMI 3.0: adjoints too)
    me = bool(iface.continuous_states)
    jac = "true" if me else "false"
    tool = f"racfmu {__version__} (native)" if family == "native" else \
        f"racfmu {__version__} (PythonFMU 0.7.0)"
    common = {"modelName": iface.model, "description": iface.description,
              "author": "racfmu", "version": __version__, "generationTool": tool,
              "variableNamingConvention": "structured" if version == 2 else "flat"}
    if version == 2:
        root = ET.Element("fmiModelDescription", {"fmiVersion": "2.0", "guid": guid, **common,
                                                  **({"numberOfEventIndicators": "0"}
                                                     if me else {})})
        if me:
            mex = ET.SubElement(root, "ModelExchange", {
                "modelIdentifier": iface.model, "canBeInstantiatedOnlyOncePerProcess": "false",
                "canNotUseMemoryManagementFunctions": "true", "canGetAndSetFMUstate": "true",
                "canSerializeFMUstate": "true", "providesDirectionalDerivative": "true"})
            files = ET.SubElement(mex, "SourceFiles")
            for f in sources:
                ET.SubElement(files, "File", name=f)
        cs = ET.SubElement(root, "CoSimulation", {
            "modelIdentifier": iface.model,
            **({"needsExecutionTool": "true"} if family == "python" else {}),
            "canHandleVariableCommunicationStepSize": "true",
            "canInterpolateInputs": "false", "canBeInstantiatedOnlyOncePerProcess": "false",
            "canNotUseMemoryManagementFunctions": "true", "canGetAndSetFMUstate": "true",
            "canSerializeFMUstate": "true", "providesDirectionalDerivative": jac})
        if family == "native":
            files = ET.SubElement(cs, "SourceFiles")
            for f in sources:
                ET.SubElement(files, "File", name=f)
    else:
        root = ET.Element("fmiModelDescription", {"fmiVersion": "3.0",
                                                  "instantiationToken": guid, **common})
        if me:
            ET.SubElement(root, "ModelExchange", {
                "modelIdentifier": iface.model, "canGetAndSetFMUState": "true",
                "canSerializeFMUState": "true", "canBeInstantiatedOnlyOncePerProcess": "false",
                "needsCompletedIntegratorStep": "true", "providesDirectionalDerivatives": "true",
                "providesAdjointDerivatives": "true"})
        ET.SubElement(root, "CoSimulation", {
            "modelIdentifier": iface.model, "canHandleVariableCommunicationStepSize": "true",
            "canGetAndSetFMUState": "true", "canSerializeFMUState": "true",
            "canBeInstantiatedOnlyOncePerProcess": "false", "hasEventMode": "false",
            "providesIntermediateUpdate": "false", "providesDirectionalDerivatives": jac,
            **({"providesAdjointDerivatives": "true"} if me else {})})
    reals = [v for v in iface.variables if v.type == "Real"]
    root.append(unit_definitions({v.unit for v in reals}))
    cats = ET.SubElement(root, "LogCategories")
    categories = [("logStatusWarning", "warnings (a diverged loop)"),
                  ("logStatusDiscard", "discarded steps"),
                  ("logStatusError", "errors: the variable, expected and given values"),
                  ("logAll", "all messages")]
    if family == "python":  # pythonfmu's own category for a Python exception
        categories.insert(3, ("logStatusFatal", "fatal errors (a Python exception)"))
    for name, text in categories:
        ET.SubElement(cats, "Category", name=name, description=text)
    if experiment is not None:
        start, stop, step = experiment
        ET.SubElement(root, "DefaultExperiment", startTime=repr(start), stopTime=repr(stop),
                      stepSize=repr(step))
    mv = ET.SubElement(root, "ModelVariables")
    index = {v.name: i for i, v in enumerate(iface.variables)}
    for vr, v in enumerate(iface.variables):
        attrs = {"name": v.name, "valueReference": str(vr), "description": v.description,
                 "causality": v.causality, "variability": v.variability}
        calculated = v.causality in ("output", "local")
        if calculated:
            # every output (and state, and derivative) is computed at exitInitializationMode
            # (from the parameters and the inputs): FMI's initial="calculated", no start,
            # listed among the InitialUnknowns
            attrs["initial"] = "calculated"
        tattrs: dict[str, str] = {}
        if v.derivative:  # FMI 2.0: the state's 1-based index; FMI 3.0: its value reference
            tattrs["derivative"] = str(index[v.derivative] + (version == 2))
        if v.type == "Real":
            if not calculated:
                tattrs["start"] = xml_double(float(v.start))
            tattrs["unit"] = v.unit
            if v.unit in DISPLAY_UNITS:
                tattrs["displayUnit"] = DISPLAY_UNITS[v.unit][0]
        elif not calculated:
            tattrs["start"] = str(int(v.start)) if v.type == "Integer" else \
                ("true" if v.start else "false")
        for key, lim in (("min", v.min), ("max", v.max)):
            # an infinite bound is written as none: absent means unbounded, and FMI
            # Library's FMI 3.0 parser refuses max="INF" (a valid xs:double)
            if lim is not None and not (v.type == "Real" and math.isinf(lim)):
                tattrs[key] = str(int(lim)) if v.type == "Integer" else xml_double(lim)
        if version == 2:
            sv = ET.SubElement(mv, "ScalarVariable", attrs)
            ET.SubElement(sv, v.type, tattrs)
        else:
            ET.SubElement(mv, _fmi3_type(v), {**attrs, **tattrs})
    if version == 3:  # FMI 3.0: the independent variable, after the table's value references
        ET.SubElement(mv, "Float64", name="time", valueReference=str(len(iface.variables)),
                      causality="independent", variability="continuous",
                      description="simulation time", unit="s")
    ms = ET.SubElement(root, "ModelStructure")

    def unknowns(parent: ET.Element, tag: str, which: list[int]) -> None:
        for vr in which:
            v = iface.variables[vr]
            # the knowns: the inputs with direct feedthrough and the states (in Model
            # Exchange), in index order; FMI 2.0 refers to variables by their 1-based
            # index, FMI 3.0 by value reference
            refs = [str(i + (version == 2)) for i in
                    sorted(index[d] for d in (*(v.depends or ()), *(v.states if me else ())))]
            attrs = {"dependencies": " ".join(refs)}
            if refs:
                attrs["dependenciesKind"] = " ".join("dependent" for _ in refs)
            key = {"index": str(vr + 1)} if version == 2 else {"valueReference": str(vr)}
            ET.SubElement(parent, tag, {**key, **attrs})

    outputs = [vr for vr, v in enumerate(iface.variables) if v.causality == "output"]
    derivatives = [vr for vr, v in enumerate(iface.variables) if v.derivative]
    if version == 2:
        unknowns(ET.SubElement(ms, "Outputs"), "Unknown", outputs)
        if derivatives:
            unknowns(ET.SubElement(ms, "Derivatives"), "Unknown", derivatives)
    else:
        unknowns(ms, "Output", outputs)
        unknowns(ms, "ContinuousStateDerivative", derivatives)
    # the outputs, the states and their derivatives again as initial unknowns; no
    # dependencies attribute: each may depend on every known (parameters and inputs) at
    # initialization
    outputs = sorted([*outputs, *(index[v.name] for v in iface.continuous_states),
                      *derivatives])
    if version == 2:
        inits = ET.SubElement(ms, "InitialUnknowns")
        for vr in outputs:
            ET.SubElement(inits, "Unknown", index=str(vr + 1))
    else:
        for vr in outputs:
            ET.SubElement(ms, "InitialUnknown", valueReference=str(vr))
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def build_description(iface: Interface, sources: list[str],
                      options: tuple[str, ...] = FMU_OPTIONS) -> bytes:
    """``sources/buildDescription.xml`` of an FMI 3.0 FMU: C99, the compiler options its
    bits depend on (:data:`racfmu.export.toolchain.FMU_OPTIONS`), no definitions needed.
    """
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    bc = ET.SubElement(root, "BuildConfiguration", modelIdentifier=iface.model)
    sfs = ET.SubElement(bc, "SourceFileSet", language="C99",
                        compilerOptions=" ".join(options))
    for f in sources:
        ET.SubElement(sfs, "SourceFile", name=f)
    ET.SubElement(bc, "Library", name="m")
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def cmake_lists(iface: Interface, sources: list[str]) -> str:
    """``sources/CMakeLists.txt``: the FMU's binary from its sources alone, with the options
    its bits depend on (the same as :func:`build_description`'s, for FMI 2.0 too).

    ``cmake -S sources -B out && cmake --build out`` gives ``<model>.so`` (``.dll``) with only
    the FMI functions exported and no contraction to FMA, as ``racfmu build`` compiles it.
    """
    name = iface.model
    return "\n".join([
        "# generated by racfmu build: the FMU's binary from these sources alone",
        "cmake_minimum_required(VERSION 3.10)",
        f"project({name} C)",
        f"add_library({name} SHARED {' '.join(sources)})",
        f'set_target_properties({name} PROPERTIES PREFIX "" C_STANDARD 99 '
        "C_STANDARD_REQUIRED ON C_EXTENSIONS OFF C_VISIBILITY_PRESET hidden)",
        "if(MSVC)",
        f"  target_compile_options({name} PRIVATE /fp:precise)",
        "else()",
        "  # no a*b+c contracted to an FMA: the same bits as the Python runtime",
        f"  target_compile_options({name} PRIVATE -ffp-contract=off)",
        "endif()",
        "if(NOT WIN32)",
        f"  target_link_libraries({name} PRIVATE m)",
        "endif()",
        ""])


def stable_identity(md: bytes, digest: str) -> bytes:
    """The modelDescription with a guid made from what the FMU is (the description without
    guid and date, and the package digest) and without generationDateAndTime.

    pythonfmu 0.7.0 writes a time-based guid and the build's date, so two builds of the same
    sources were two FMUs; now a rebuild that changes nothing keeps the FMU's identity (which
    a campaign's resume and the reproduction's reuse of results compare), and any change of
    interface, start value, design or code gives a new guid.
    """
    root = ET.fromstring(md)
    root.attrib.pop("generationDateAndTime", None)
    root.set("guid", "")
    body = ET.tostring(root, encoding="utf-8")
    seed = hashlib.sha256(body + digest.encode()).hexdigest()
    root.set("guid", str(uuid.uuid5(uuid.NAMESPACE_URL, "racfmu-python:" + seed)))
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def check_against_table(xml_text: bytes, iface: Interface) -> None:
    """The modelDescription pythonfmu wrote has exactly the table's variables, in order.

    Raises
    ------
    RacfmuError
        A variable missing, extra, out of order or with another causality, variability or
        type (the adapter did not register its table).
    """
    root = ET.fromstring(xml_text)
    got = [(sv.get("name"), sv.get("causality"), sv.get("variability"), next(iter(sv)).tag)
           for sv in root.find("ModelVariables").findall("ScalarVariable")]
    want = [(v.name, v.causality, v.variability, v.type)
            for v in iface.for_family("python").variables]
    if got != want:
        bad = next((i for i, (g, w) in enumerate(zip(got, want, strict=False)) if g != w),
                   min(len(got), len(want)))
        raise RacfmuError(
            f"{iface.model}: modelDescription variable {bad + 1}: expected "
            f"{want[bad] if bad < len(want) else 'none'} (the interface table), got "
            f"{got[bad] if bad < len(got) else 'none'}")
