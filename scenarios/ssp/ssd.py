"""SystemStructure.ssd (SSP 1.0): the rig's components, connectors, connections and experiment.

Why SSP 1.0 and these prefixes: FMU Manipulation Toolbox 2.0 reads the SSP 1.0 namespace only,
and libcosim's reader matches the literal element names ``ssd:...``, ``ssc:...``, ``ssv:...`` and
``osp:...`` (it does not resolve namespaces), so the file uses exactly those prefixes. The step
size has no place in SSP 1.0 itself; it goes into the Open Simulation Platform's annotation of the
DefaultExperiment (``osp:FixedStepAlgorithm baseStepSize``), the one libcosim reads (the rig's own
data, scenario file and DBC, are under ``extra/``: scenarios/ssp/export.py). :func:`to_xml`
writes, :func:`parse` reads (any SSP 1.0 SSD, whatever its prefixes, for ``toast run``).
"""
from __future__ import annotations

from dataclasses import dataclass

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OSP_ANNOTATION = "com.opensimulationplatform"
FMU_TYPE = "application/x-fmu-sharedlibrary"
KINDS = ("input", "output", "parameter", "calculatedParameter", "inout")
TYPES = ("Real", "Integer", "Boolean", "String")
# every namespace declared on the root: libcosim's reader (boost property_tree) takes an element's
# xmlns attributes for a child and stops at it ("Unknown algorithm: <xmlattr>")
NSMAP = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS}


class SsdError(ValueError):
    """The SSD is not one this reader understands; the message is one line naming the element."""


@dataclass(frozen=True)
class Connector:
    name: str
    kind: str  # input, output, parameter, ...
    type: str = "Real"  # Real, Integer, Boolean, String (SSP 1.0 ssc types)


@dataclass(frozen=True)
class Component:
    name: str
    source: str  # the FMU's path inside the archive, e.g. resources/Pendulum.fmu
    connectors: tuple[Connector, ...] = ()
    bindings: tuple[str, ...] = ()  # ParameterBinding sources (.ssv paths inside the archive)

    def connector(self, name: str) -> Connector | None:
        return next((c for c in self.connectors if c.name == name), None)


@dataclass(frozen=True)
class Connection:
    """A signal connection; an element of None is the system itself (a system-level connector)."""

    start_element: str | None
    start_connector: str
    end_element: str | None
    end_connector: str


@dataclass(frozen=True)
class SystemStructure:
    name: str
    system: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    start_time: float = 0.0
    stop_time: float | None = None
    step_size: float | None = None  # the OSP annotation's baseStepSize (SSP 1.0 has no step size)
    system_connectors: tuple[Connector, ...] = ()
    description: str = ""

    def component(self, name: str) -> Component | None:
        return next((c for c in self.components if c.name == name), None)


def _num(value: float) -> str:
    """A float as the shortest text that reads back to the same double (xs:double accepts it)."""
    return repr(float(value))


def to_xml(s: SystemStructure) -> bytes:
    """The SSD as UTF-8 XML, elements in the order the SSP 1.0 schema requires."""
    from lxml import etree

    E = lambda ns, tag: f"{{{ns}}}{tag}"  # noqa: E731
    root = etree.Element(E(SSD_NS, "SystemStructureDescription"), nsmap=NSMAP,
                         attrib={"version": "1.0", "name": s.name, "generationTool": "toast-sil (toast ssp export)"})
    if s.description:
        root.set("description", s.description)
    system = etree.SubElement(root, E(SSD_NS, "System"), attrib={"name": s.system})

    def connectors(parent, items: tuple[Connector, ...]) -> None:
        if not items:
            return
        box = etree.SubElement(parent, E(SSD_NS, "Connectors"))
        for c in items:
            el = etree.SubElement(box, E(SSD_NS, "Connector"), attrib={"name": c.name, "kind": c.kind})
            etree.SubElement(el, E(SSC_NS, c.type))

    connectors(system, s.system_connectors)
    elements = etree.SubElement(system, E(SSD_NS, "Elements"))
    for comp in s.components:
        el = etree.SubElement(elements, E(SSD_NS, "Component"),
                              attrib={"name": comp.name, "type": FMU_TYPE, "source": comp.source})
        connectors(el, comp.connectors)
        if comp.bindings:
            box = etree.SubElement(el, E(SSD_NS, "ParameterBindings"))
            for src in comp.bindings:
                etree.SubElement(box, E(SSD_NS, "ParameterBinding"), attrib={"source": src})
    if s.connections:
        box = etree.SubElement(system, E(SSD_NS, "Connections"))
        for c in s.connections:
            attrib = {}
            if c.start_element is not None:
                attrib["startElement"] = c.start_element
            attrib["startConnector"] = c.start_connector
            if c.end_element is not None:
                attrib["endElement"] = c.end_element
            attrib["endConnector"] = c.end_connector
            etree.SubElement(box, E(SSD_NS, "Connection"), attrib=attrib)
    exp = etree.SubElement(root, E(SSD_NS, "DefaultExperiment"), attrib={"startTime": _num(s.start_time)})
    if s.stop_time is not None:
        exp.set("stopTime", _num(s.stop_time))
    if s.step_size is not None:
        notes = etree.SubElement(exp, E(SSD_NS, "Annotations"))
        osp = etree.SubElement(notes, E(SSC_NS, "Annotation"), attrib={"type": OSP_ANNOTATION})
        algo = etree.SubElement(osp, E(OSP_NS, "Algorithm"))
        etree.SubElement(algo, E(OSP_NS, "FixedStepAlgorithm"), attrib={"baseStepSize": _num(s.step_size)})
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _float(el, attr: str, where: str, default: float | None = None) -> float | None:
    raw = el.get(attr)
    if raw is None:
        return default
    try:
        return float(raw)
    except ValueError:
        raise SsdError(f"{where}: {attr}={raw!r} is not a number") from None


def _required(el, attr: str, where: str) -> str:
    value = el.get(attr)
    if value is None or not value.strip():
        raise SsdError(f"{where}: no {attr} attribute")
    return value


def _connectors(parent, where: str) -> tuple[Connector, ...]:
    box = parent.find(f"{{{SSD_NS}}}Connectors")
    if box is None:
        return ()
    out = []
    for el in box.findall(f"{{{SSD_NS}}}Connector"):
        name = _required(el, "name", f"{where} Connector")
        kind = _required(el, "kind", f"{where} Connector {name!r}")
        if kind not in KINDS:
            raise SsdError(f"{where} Connector {name!r}: kind {kind!r} (SSP 1.0 kinds: {', '.join(KINDS)})")
        types = [c.tag.split("}")[-1] for c in el if isinstance(c.tag, str) and c.tag.startswith(f"{{{SSC_NS}}}")]
        ctype = next((t for t in types if t in TYPES), None)
        if ctype is None:
            raise SsdError(f"{where} Connector {name!r}: no type among {', '.join('ssc:' + t for t in TYPES)} "
                           f"(found {', '.join(types) or 'none'})")
        out.append(Connector(name, kind, ctype))
    return tuple(out)


def parse(data: bytes, where: str = "SystemStructure.ssd") -> SystemStructure:
    """An SSP 1.0 SSD read into :class:`SystemStructure`; anything else is an :class:`SsdError`."""
    from lxml import etree

    try:
        root = etree.fromstring(data, parser=etree.XMLParser(resolve_entities=False, no_network=True))
    except etree.XMLSyntaxError as exc:
        raise SsdError(f"{where}: not XML: {exc}") from None
    if root.tag != f"{{{SSD_NS}}}SystemStructureDescription":
        raise SsdError(f"{where}: the root element is {root.tag!r}, expected SystemStructureDescription in the "
                       f"SSP 1.0 namespace {SSD_NS}")
    name = _required(root, "name", where)
    system = root.find(f"{{{SSD_NS}}}System")
    if system is None:
        raise SsdError(f"{where}: no System element")
    sys_name = _required(system, "name", f"{where} System")
    comps: list[Component] = []
    elements = system.find(f"{{{SSD_NS}}}Elements")
    for el in (elements if elements is not None else ()):
        if not isinstance(el.tag, str):
            continue
        tag = el.tag.split("}")[-1]
        if tag != "Component":
            raise SsdError(f"{where}: Elements holds a {tag}; this reader takes Components (FMUs) only")
        cname = _required(el, "name", f"{where} Component")
        source = _required(el, "source", f"{where} Component {cname!r}")
        ctype = el.get("type", FMU_TYPE)
        if ctype != FMU_TYPE:
            raise SsdError(f"{where} Component {cname!r}: type {ctype!r}; only FMUs ({FMU_TYPE})")
        bindings = []
        box = el.find(f"{{{SSD_NS}}}ParameterBindings")
        for b in (box.findall(f"{{{SSD_NS}}}ParameterBinding") if box is not None else ()):
            src = b.get("source")
            if src is None:
                raise SsdError(f"{where} Component {cname!r}: a ParameterBinding without source (inline "
                               "ParameterValues are not read)")
            bindings.append(src)
        if any(c.name == cname for c in comps):
            raise SsdError(f"{where}: two Components named {cname!r}")
        comps.append(Component(cname, source, _connectors(el, f"{where} Component {cname!r}"), tuple(bindings)))
    conns = []
    box = system.find(f"{{{SSD_NS}}}Connections")
    for el in (box.findall(f"{{{SSD_NS}}}Connection") if box is not None else ()):
        w = f"{where} Connection"
        conns.append(Connection(el.get("startElement"), _required(el, "startConnector", w),
                                el.get("endElement"), _required(el, "endConnector", w)))
    start, stop, step = 0.0, None, None
    exp = root.find(f"{{{SSD_NS}}}DefaultExperiment")
    if exp is not None:
        start = _float(exp, "startTime", f"{where} DefaultExperiment", 0.0)
        stop = _float(exp, "stopTime", f"{where} DefaultExperiment")
        fixed = exp.find(f".//{{{OSP_NS}}}FixedStepAlgorithm")
        if fixed is not None:
            step = _float(fixed, "baseStepSize", f"{where} osp:FixedStepAlgorithm")
    return SystemStructure(name, sys_name, tuple(comps), tuple(conns), start, stop, step,
                           _connectors(system, f"{where} System"), root.get("description", ""))
