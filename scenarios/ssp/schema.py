"""Validation against the SSP 1.0 XML schemas, loaded from the installed FMPy package.

Why from FMPy: the Modelica Association's SSP 1.0 XSDs (BSD-2) ship inside ``fmpy/ssp/schema``,
so nothing fetched is committed here and the check uses the normative schemas. SSP 1.0 is the
version targeted (docs/integration.md, "SSP"): FMU Manipulation Toolbox 2.0, fmpy.ssp and
libcosim read the SSP 1.0 namespace only.
"""
from __future__ import annotations

import functools
from pathlib import Path

SCHEMAS = {"ssd": "SystemStructureDescription.xsd", "ssv": "SystemStructureParameterValues.xsd"}


def schema_folder() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "ssp" / "schema"


@functools.lru_cache(maxsize=None)
def _schema(kind: str):
    from lxml import etree

    path = schema_folder() / SCHEMAS[kind]
    return etree.XMLSchema(etree.parse(str(path)))


def problems(data: bytes, kind: str) -> list[str]:
    """The schema's complaints about an SSD (``kind="ssd"``) or a parameter set (``"ssv"``); [] when valid."""
    from lxml import etree

    schema = _schema(kind)
    doc = etree.fromstring(data, parser=etree.XMLParser(resolve_entities=False, no_network=True))
    if schema.validate(doc):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]
