"""Systems as SSP 1.0: the :class:`System` data model, read from and written to .ssp/.ssd.

A system is a list of components (instance name + FMU file), connections
(component.variable -> component.variable, output to input) and parameter bindings
(values per component.variable), with an optional base step size [s] and per-component
step size hints [s]. The step sizes are written as libcosim's annotations
(``osp:FixedStepAlgorithm baseStepSize`` under ``ssd:DefaultExperiment`` and
``osp:StepSizeHint value`` per component, annotation type ``com.opensimulationplatform``),
which libcosim parses by literal prefix, so the writer keeps the prefixes ssd/ssc/ssv/osp.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import weakref
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from urllib.parse import quote, unquote

from fmpy.model_description import ModelDescription, ScalarVariable

from .errors import FmuFileError, SystemStructureError
from .slave import described, safe_extract

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OSP_ANNOTATION_TYPE = "com.opensimulationplatform"
PARAMETERS_NAME = "resources/parameters.ssv"  # the bindings as one SSP parameter set
SSD_NAME = "SystemStructure.ssd"
_NS = {"ssd": SSD, "ssc": SSC, "ssv": SSV, "osp": OSP}
_TYPES = ("Real", "Integer", "Boolean", "String")  # parameter bindings and connectors
_CONNECTABLE = ("Real", "Integer", "Boolean")
_KINDS = {"input", "output", "parameter", "calculatedParameter"}
for _prefix, _uri in _NS.items():
    ET.register_namespace(_prefix, _uri)

Value = float | int | bool | str


@dataclass
class Component:
    """One FMU instance: name, FMU file, parameter values by variable name, step hint [s]."""

    name: str
    source: Path
    parameters: dict[str, Value] = field(default_factory=dict)
    step_size_hint: float | None = None

    def __post_init__(self) -> None:
        self.source = Path(self.source)


@dataclass(frozen=True)
class Connection:
    """A connection from an output to an input: start_component.start_variable -> end."""

    start_component: str
    start_variable: str
    end_component: str
    end_variable: str

    @classmethod
    def parse(cls, start: str, end: str) -> Connection:
        """From 'component.variable' strings (split at the first dot)."""
        return cls(*split_name(start), *split_name(end))

    def __str__(self) -> str:
        return (
            f"{self.start_component}.{self.start_variable} -> "
            f"{self.end_component}.{self.end_variable}"
        )


@dataclass
class System:
    """Components (in order), connections, step sizes [s] and default experiment [s]."""

    name: str = "system"
    components: list[Component] = field(default_factory=list)
    connections: list[Connection] = field(default_factory=list)
    base_step_size: float | None = None
    start_time: float = 0.0
    stop_time: float | None = None

    def component(self, name: str) -> Component:
        """The component called name, or SystemStructureError."""
        for comp in self.components:
            if comp.name == name:
                return comp
        raise SystemStructureError(f"system {self.name!r}: no component named {name!r}")

    def variable(self, component: str, variable: str) -> ScalarVariable:
        """The model variable component.variable, or SystemStructureError."""
        md = model_description(self.component(component).source)
        for var in md.modelVariables:
            if var.name == variable:
                return var
        raise SystemStructureError(
            f"system {self.name!r}: component {component!r} "
            f"({md.modelName}) has no variable {variable!r}"
        )

    def validate(self) -> None:
        """Check names, causalities (output -> input), types and single drivers."""
        names = [c.name for c in self.components]
        for name in names:
            if names.count(name) > 1 or "." in name or not name:
                raise SystemStructureError(
                    f"system {self.name!r}: component name {name!r} is empty, "
                    "contains a dot or is not unique"
                )
        for comp in self.components:
            _ = model_description(comp.source)
            for var_name, value in comp.parameters.items():
                _check_binding(self, comp.name, var_name, value)
        driven: dict[tuple[str, str], Connection] = {}
        for conn in self.connections:
            _check_connection(self, conn)
            key = (conn.end_component, conn.end_variable)
            if key in driven:
                raise SystemStructureError(
                    f"system {self.name!r}: input {conn.end_component}.{conn.end_variable} "
                    f"is driven twice ({driven[key]} and {conn})"
                )
            driven[key] = conn


def split_name(qualified: str) -> tuple[str, str]:
    """'component.variable' -> (component, variable), split at the first dot."""
    component, dot, variable = qualified.partition(".")
    if not dot or not component or not variable:
        raise SystemStructureError(f"expected 'component.variable', got {qualified!r}")
    return component, variable


@lru_cache(maxsize=64)
def _cached_model_description(path: str, mtime: float) -> ModelDescription:
    try:
        with zipfile.ZipFile(path) as fmu:
            text = fmu.read("modelDescription.xml")
        return described(path, text)[0]
    except FileNotFoundError:
        raise FmuFileError(f"FMU file not found: {path}") from None
    except zipfile.BadZipFile as exc:
        raise FmuFileError(f"{path}: not a valid FMU (zip) file: {exc}") from exc
    except Exception as exc:
        raise FmuFileError(f"{path}: cannot read modelDescription.xml: {exc}") from exc


def model_description(source: str | Path) -> ModelDescription:
    """The FMU's model description (cached per path and modification time)."""
    path = Path(source)
    if not path.is_file():
        raise FmuFileError(f"FMU file not found: {path}")
    return _cached_model_description(str(path.resolve()), path.stat().st_mtime)


def _check_binding(system: System, component: str, name: str, value: Value) -> None:
    var = system.variable(component, name)
    where = f"system {system.name!r}: parameter binding {component}.{name}"
    if var.causality not in ("parameter", "input") and var.initial not in ("exact", "approx"):
        raise SystemStructureError(f"{where}: variable has causality {var.causality}")
    is_bool = isinstance(value, bool)
    fits = {
        "Real": isinstance(value, int | float) and not is_bool,
        "Integer": isinstance(value, int) and not is_bool,
        "Boolean": is_bool,
        "String": isinstance(value, str),
    }.get(var.type, False)
    if not fits:
        raise SystemStructureError(
            f"{where}: {type(value).__name__} value {value!r} for a {var.type} variable"
        )


def _check_connection(system: System, conn: Connection) -> None:
    start = system.variable(conn.start_component, conn.start_variable)
    end = system.variable(conn.end_component, conn.end_variable)
    where = f"system {system.name!r}: connection {conn}"
    if start.causality != "output" or end.causality != "input":
        raise SystemStructureError(
            f"{where}: causality mismatch, {start.causality} -> {end.causality} "
            "(must be output -> input)"
        )
    if start.type != end.type:
        raise SystemStructureError(f"{where}: type mismatch, {start.type} -> {end.type}")
    if start.type not in _CONNECTABLE:
        raise SystemStructureError(f"{where}: type {start.type} is not supported")


# -- reading ----------------------------------------------------------------------------


def read_system(path: str | Path, extract_dir: str | Path | None = None) -> System:
    """Read and validate a system from an .ssp archive or an .ssd file.

    An .ssp is extracted (safely) into extract_dir, or into a temporary folder that is
    removed when the returned System is garbage collected; FMU sources are resolved
    relative to the .ssd.
    """
    path = Path(path)
    if not path.is_file():
        raise FmuFileError(f"system file not found: {path}")
    if path.suffix.lower() == ".ssp":
        temporary = extract_dir is None
        folder = Path(tempfile.mkdtemp(prefix="ssp_") if extract_dir is None else extract_dir)
        safe_extract(path, folder, required=SSD_NAME)
        system = _parse_ssd(folder / SSD_NAME)
        if temporary:
            weakref.finalize(system, shutil.rmtree, folder, True)
    else:
        system = _parse_ssd(path)
    system.validate()
    return system


def _parse_ssd(path: Path) -> System:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SystemStructureError(f"{path}: not valid XML: {exc}") from exc
    if root.tag != f"{{{SSD}}}SystemStructureDescription":
        raise SystemStructureError(f"{path}: root is not ssd:SystemStructureDescription")
    sys_el = _require(root, "ssd:System", path)
    system = System(name=sys_el.get("name", root.get("name", "system")))
    declared: dict[str, set[str | None] | None] = {}
    for el in _require(sys_el, "ssd:Elements", path).findall("ssd:Component", _NS):
        comp = Component(
            name=el.get("name", ""),
            source=(path.parent / unquote(el.get("source", ""))).resolve(),
            parameters=_parse_parameters(el),
            step_size_hint=_osp_value(el, "osp:StepSizeHint", "value"),
        )
        system.components.append(comp)
        connectors = el.find("ssd:Connectors", _NS)
        declared[comp.name] = (
            None
            if connectors is None
            else {c.get("name") for c in connectors.findall("ssd:Connector", _NS)}
        )
    connections = sys_el.find("ssd:Connections", _NS)
    for el in [] if connections is None else connections.findall("ssd:Connection", _NS):
        conn = Connection(
            el.get("startElement", ""),
            el.get("startConnector", ""),
            el.get("endElement", ""),
            el.get("endConnector", ""),
        )
        for comp_name, var_name in (
            (conn.start_component, conn.start_variable),
            (conn.end_component, conn.end_variable),
        ):
            if comp_name not in declared:
                raise SystemStructureError(
                    f"{path}: connection {conn}: unknown component {comp_name!r}"
                )
            names = declared[comp_name]
            if names is not None and var_name not in names:
                raise SystemStructureError(
                    f"{path}: connection {conn}: {comp_name!r} declares no connector {var_name!r}"
                )
        system.connections.append(conn)
    experiment = root.find("ssd:DefaultExperiment", _NS)
    if experiment is not None:
        system.start_time = float(experiment.get("startTime", 0.0))
        stop = experiment.get("stopTime")
        system.stop_time = None if stop is None else float(stop)
        system.base_step_size = _osp_value(
            experiment, "osp:Algorithm/osp:FixedStepAlgorithm", "baseStepSize"
        )
    return system


def _require(parent: ET.Element, tag: str, path: Path) -> ET.Element:
    el = parent.find(tag, _NS)
    if el is None:
        raise SystemStructureError(f"{path}: missing element {tag}")
    return el


def _osp_value(parent: ET.Element, tag: str, attribute: str) -> float | None:
    """A float attribute of an OSP annotation child of parent, if present."""
    for annotation in parent.findall("ssd:Annotations/ssc:Annotation", _NS):
        if annotation.get("type") == OSP_ANNOTATION_TYPE:
            el = annotation.find(tag, _NS)
            if el is not None and (value := el.get(attribute)) is not None:
                return float(value)
    return None


def _parse_parameters(component: ET.Element) -> dict[str, Value]:
    values: dict[str, Value] = {}
    path = "ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet"
    for pset in component.findall(path, _NS):
        for param in pset.findall("ssv:Parameters/ssv:Parameter", _NS):
            for type_ in _TYPES:
                el = param.find(f"ssv:{type_}", _NS)
                if el is not None:
                    values[param.get("name", "")] = _from_text(type_, el.get("value", ""))
    return values


def _from_text(type_: str, text: str) -> Value:
    if type_ == "Real":
        return float(text)
    if type_ == "Integer":
        return int(text)
    if type_ == "String":
        return text
    return text.strip().lower() in ("true", "1")


# -- writing ----------------------------------------------------------------------------


def write_ssp(system: System, path: str | Path) -> Path:
    """Write system as an .ssp: SystemStructure.ssd plus resources/<fmu files>, and every
    parameter binding again as an SSP parameter set, PARAMETERS_NAME, for importers that
    take bindings only as such (FMPy: ``simulate_ssp(..., parameter_set=
    fmpy.ssp.ssd.read_ssv(path, PARAMETERS_NAME))``)."""
    system.validate()
    path = Path(path)
    sources = _resource_names(system)
    tree = _to_xml(system, {name: f"resources/{res}" for name, (_, res) in sources.items()})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(SSD_NAME, _xml_bytes(tree))
        archive.writestr(PARAMETERS_NAME, _xml_bytes(_parameter_set(system)))
        for src, res in {v for v in sources.values()}:
            archive.write(src, f"resources/{res}")
    return path


def write_ssd(system: System, path: str | Path) -> Path:
    """Write system as an .ssd whose FMU sources are relative to its folder."""
    system.validate()
    path = Path(path)
    folder = path.resolve().parent
    relative = {
        c.name: Path(os.path.relpath(c.source.resolve(), folder)).as_posix()
        for c in system.components
    }
    path.write_bytes(_xml_bytes(_to_xml(system, relative)))
    return path


def _resource_names(system: System) -> dict[str, tuple[Path, str]]:
    """Component name -> (FMU file, unique file name under resources/)."""
    names: dict[Path, str] = {}
    out = {}
    for comp in system.components:
        src = comp.source.resolve()
        if src not in names:
            stem, suffix, n = src.stem, src.suffix, 1
            candidate = src.name
            while candidate in names.values():
                n += 1
                candidate = f"{stem}_{n}{suffix}"
            names[src] = candidate
        out[comp.name] = (src, names[src])
    return out


def _tag(prefix: str, name: str) -> str:
    return f"{{{_NS[prefix]}}}{name}"


def _to_xml(system: System, sources: dict[str, str]) -> ET.Element:
    root = ET.Element(
        _tag("ssd", "SystemStructureDescription"), {"name": system.name, "version": "1.0"}
    )
    sys_el = ET.SubElement(root, _tag("ssd", "System"), {"name": system.name})
    elements = ET.SubElement(sys_el, _tag("ssd", "Elements"))
    for comp in system.components:
        el = ET.SubElement(
            elements,
            _tag("ssd", "Component"),
            {
                "name": comp.name,
                "source": quote(sources[comp.name]),
                "type": "application/x-fmu-sharedlibrary",
            },
        )
        _write_connectors(el, model_description(comp.source), _used(system, comp))
        if comp.parameters:
            _write_parameters(system, comp, el)
        if comp.step_size_hint is not None:
            annotation = _osp_annotation(el)
            ET.SubElement(
                annotation, _tag("osp", "StepSizeHint"), {"value": repr(comp.step_size_hint)}
            )
    if system.connections:
        conns = ET.SubElement(sys_el, _tag("ssd", "Connections"))
        for c in system.connections:
            ET.SubElement(
                conns,
                _tag("ssd", "Connection"),
                {
                    "startElement": c.start_component,
                    "startConnector": c.start_variable,
                    "endElement": c.end_component,
                    "endConnector": c.end_variable,
                },
            )
    experiment = {"startTime": repr(float(system.start_time))}
    if system.stop_time is not None:
        experiment["stopTime"] = repr(float(system.stop_time))
    exp_el = ET.SubElement(root, _tag("ssd", "DefaultExperiment"), experiment)
    if system.base_step_size is not None:
        algorithm = ET.SubElement(_osp_annotation(exp_el), _tag("osp", "Algorithm"))
        ET.SubElement(
            algorithm,
            _tag("osp", "FixedStepAlgorithm"),
            {"baseStepSize": repr(system.base_step_size)},
        )
    return root


def _osp_annotation(parent: ET.Element) -> ET.Element:
    annotations = ET.SubElement(parent, _tag("ssd", "Annotations"))
    return ET.SubElement(annotations, _tag("ssc", "Annotation"), {"type": OSP_ANNOTATION_TYPE})


def _used(system: System, comp: Component) -> set[str]:
    """The variables of ``comp`` the system connects: the only connectors written, so
    that an importer that drives every declared input (FMPy's simulate_ssp feeds them 0)
    finds none it should leave alone (bindings name their variables themselves)."""
    used = set()
    for c in system.connections:
        if c.start_component == comp.name:
            used.add(c.start_variable)
        if c.end_component == comp.name:
            used.add(c.end_variable)
    return used


def _write_connectors(component: ET.Element, md: ModelDescription, used: set[str]) -> None:
    connectors = ET.SubElement(component, _tag("ssd", "Connectors"))
    for var in md.modelVariables:
        if var.name in used and var.causality in _KINDS and var.type in _TYPES:
            el = ET.SubElement(
                connectors, _tag("ssd", "Connector"), {"name": var.name, "kind": var.causality}
            )
            ET.SubElement(el, _tag("ssc", var.type))


def _write_parameters(system: System, comp: Component, component: ET.Element) -> None:
    binding = ET.SubElement(
        ET.SubElement(component, _tag("ssd", "ParameterBindings")), _tag("ssd", "ParameterBinding")
    )
    pset = ET.SubElement(
        ET.SubElement(binding, _tag("ssd", "ParameterValues")),
        _tag("ssv", "ParameterSet"),
        {"version": "1.0", "name": "initialValues"},
    )
    params = ET.SubElement(pset, _tag("ssv", "Parameters"))
    for name, value in comp.parameters.items():
        type_ = system.variable(comp.name, name).type
        el = ET.SubElement(params, _tag("ssv", "Parameter"), {"name": name})
        ET.SubElement(el, _tag("ssv", type_), {"value": _to_text(type_, value)})


def _parameter_set(system: System) -> ET.Element:
    """An ssv:ParameterSet of the bindings that change a start value, named
    'component.variable' (the others change nothing; leaving them out also spares FMPy,
    which sets every Boolean binding true, "false" included)."""
    pset = ET.Element(_tag("ssv", "ParameterSet"), {"version": "1.0", "name": system.name})
    params = ET.SubElement(pset, _tag("ssv", "Parameters"))
    for comp in system.components:
        for name, value in comp.parameters.items():
            var = system.variable(comp.name, name)
            type_ = var.type
            if var.start is not None and _from_text(type_, str(var.start)) == value:
                continue
            el = ET.SubElement(params, _tag("ssv", "Parameter"), {"name": f"{comp.name}.{name}"})
            ET.SubElement(el, _tag("ssv", type_), {"value": _to_text(type_, value)})
    return pset


def _to_text(type_: str, value: Value) -> str:
    if type_ == "Real":
        return repr(float(value))
    if type_ == "Integer":
        return str(int(value))
    if type_ == "String":
        return str(value)
    return "true" if value else "false"


def _xml_bytes(root: ET.Element) -> bytes:
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
