"""Parameter sets (.ssv, SSP 1.0): named, typed values that an SSD binds to a component.

Why one file per component: libcosim applies the first ParameterBinding of a component only, and
fmpy.ssp applies none (the caller passes the values as ``parameter_set``), so each component gets
exactly one set holding all its values. Value types follow the FMU variable (Real, Integer,
Boolean, String); a float is written as Python's repr, the shortest text that reads back to the
same double.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from scenarios.ssp.ssd import SSC_NS, SSV_NS, SsdError

Value = float | int | bool | str


@dataclass(frozen=True)
class ParameterSet:
    name: str
    values: dict[str, Value]  # parameter name -> value, in file order


def ssv_type(value: Value) -> str:
    """The ssv element for a Python value (bool before int: a bool is an int in Python)."""
    if isinstance(value, bool):
        return "Boolean"
    if isinstance(value, int):
        return "Integer"
    if isinstance(value, float):
        return "Real"
    if isinstance(value, str):
        return "String"
    raise TypeError(f"no SSP 1.0 parameter type for {type(value).__name__} {value!r}")


def _text(value: Value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def to_xml(ps: ParameterSet) -> bytes:
    from lxml import etree

    root = etree.Element(f"{{{SSV_NS}}}ParameterSet", nsmap={"ssv": SSV_NS, "ssc": SSC_NS},
                         attrib={"version": "1.0", "name": ps.name})
    box = etree.SubElement(root, f"{{{SSV_NS}}}Parameters")
    for name, value in ps.values.items():
        p = etree.SubElement(box, f"{{{SSV_NS}}}Parameter", attrib={"name": name})
        etree.SubElement(p, f"{{{SSV_NS}}}{ssv_type(value)}", attrib={"value": _text(value)})
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _value(kind: str, raw: str, where: str) -> Value:
    try:
        if kind == "Real":
            return float(raw)
        if kind == "Integer":
            return int(raw)
        if kind == "Boolean":
            if raw not in ("true", "false", "1", "0"):
                raise ValueError(raw)
            return raw in ("true", "1")
        return raw
    except ValueError:
        raise SsdError(f"{where}: value {raw!r} is not an ssv:{kind}") from None


def parse(data: bytes, where: str) -> ParameterSet:
    """A parameter set read back; anything that is not one is an SsdError naming ``where``."""
    from lxml import etree

    try:
        root = etree.fromstring(data, parser=etree.XMLParser(resolve_entities=False, no_network=True))
    except etree.XMLSyntaxError as exc:
        raise SsdError(f"{where}: not XML: {exc}") from None
    if root.tag != f"{{{SSV_NS}}}ParameterSet":
        raise SsdError(f"{where}: the root element is {root.tag!r}, expected an SSP 1.0 ssv:ParameterSet")
    values: dict[str, Any] = {}
    box = root.find(f"{{{SSV_NS}}}Parameters")
    for p in (box.findall(f"{{{SSV_NS}}}Parameter") if box is not None else ()):
        name = p.get("name")
        if not name:
            raise SsdError(f"{where}: a Parameter without a name")
        typed = [c for c in p if isinstance(c.tag, str) and c.tag.startswith(f"{{{SSV_NS}}}")]
        kinds = [c.tag.split("}")[-1] for c in typed]
        if not typed or kinds[0] not in ("Real", "Integer", "Boolean", "String"):
            raise SsdError(f"{where}: parameter {name!r} has no ssv:Real, Integer, Boolean or String value")
        raw = typed[0].get("value")
        if raw is None:
            raise SsdError(f"{where}: parameter {name!r} has no value attribute")
        values[name] = _value(kinds[0], raw, f"{where}: parameter {name!r}")
    return ParameterSet(root.get("name", ""), values)
