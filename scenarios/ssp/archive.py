"""An .ssp file checked and unpacked into a :class:`Rig` (``toast run RIG.ssp``, ``toast ssp check``).

Why every check here, before anything runs: a package from another tool (or a hand-edited one)
fails as one line naming the problem -- not a ZIP, no SystemStructure.ssd, a component whose FMU is
not in the archive, a connection to a port no one declares, a bound parameter the FMU does not
have or one outside the FMU's min/max -- instead of a traceback deep in the engine or an FMU.
"""
from __future__ import annotations

import json
import math
import posixpath
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scenarios.errors import UsageError
from scenarios.ssp import ssd, ssv

SSD_NAME = "SystemStructure.ssd"
RIG_FILE = "extra/org.toast-sil.rig/rig.json"
RIG_FORMAT = "toast-sil-ssp-rig"
# the ssv type each FMU variable type takes (FMI 3 and FMI 2 names)
_SSV_FOR = {"Float64": "Real", "Float32": "Real", "Real": "Real", "Int32": "Integer", "Integer": "Integer",
            "Enumeration": "Integer", "Boolean": "Boolean", "String": "String"}


class SspError(UsageError):
    """The package cannot be run: one line naming the file and the problem."""


@dataclass
class Rig:
    """An unpacked, checked SSP package; ``close`` removes the unpacked files."""

    path: Path
    folder: Path
    system: ssd.SystemStructure
    fmus: dict[str, Path]  # component -> unpacked FMU file
    fmi_versions: dict[str, str]
    variables: dict[str, dict[str, Any]]  # component -> FMU variable name -> fmpy ScalarVariable
    parameters: dict[str, dict[str, ssv.Value]] = field(default_factory=dict)  # component -> bound values
    meta: dict[str, Any] | None = None  # extra/org.toast-sil.rig/rig.json (None: a foreign package)

    def member(self, name: str) -> Path:
        return self.folder / name

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _norm(name: str) -> str:
    """An archive-relative path as the ZIP stores it (``./a/b`` -> ``a/b``)."""
    return posixpath.normpath(name.replace("\\", "/")) if name else name


def open_rig(path: str | Path) -> Rig:
    """The package at ``path`` checked and unpacked (module docstring); every problem is an SspError."""
    path = Path(path)
    where = path.name
    if path.is_dir():
        raise SspError(f"{path}: is a folder; an SSP package is a ZIP file (toast ssp export)")
    if not path.is_file():
        raise SspError(f"{path}: no such file")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise SspError(f"{where}: not an SSP package (not a ZIP archive: {exc})") from None
    with zf:
        names = {}
        for info in zf.infolist():
            n = info.filename
            if n.startswith("/") or ".." in n.replace("\\", "/").split("/") or ":" in n.split("/")[0]:
                raise SspError(f"{where}: unsafe member path {n!r} (absolute or leaving the archive)")
            names[_norm(n)] = info
        if SSD_NAME not in names:
            raise SspError(f"{where}: no {SSD_NAME} at the archive's root (not an SSP package)")
        try:
            system = ssd.parse(zf.read(names[SSD_NAME]), f"{where}: {SSD_NAME}")
        except ssd.SsdError as exc:
            raise SspError(str(exc)) from None
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise SspError(f"{where}: {SSD_NAME} cannot be read: {exc}") from None
        if not system.components:
            raise SspError(f"{where}: {SSD_NAME} has no Components")
        needed = {SSD_NAME}
        for comp in system.components:
            src = _norm(comp.source)
            if src not in names:
                raise SspError(f"{where}: component {comp.name!r}: its FMU {comp.source!r} is not in the archive")
            needed.add(src)
            for b in comp.bindings:
                if _norm(b) not in names:
                    raise SspError(f"{where}: component {comp.name!r}: parameter set {b!r} is not in the archive")
                needed.add(_norm(b))
        needed |= {n for n in names if n.startswith("extra/") and not n.endswith("/")}
        folder = Path(tempfile.mkdtemp(prefix="toast_rig_"))
        try:
            for n in sorted(needed):
                target = folder / n
                target.parent.mkdir(parents=True, exist_ok=True)
                with zf.open(names[n]) as src_f, open(target, "wb") as dst:
                    shutil.copyfileobj(src_f, dst)
        except (zipfile.BadZipFile, OSError, EOFError, RuntimeError) as exc:
            shutil.rmtree(folder, ignore_errors=True)
            raise SspError(f"{where}: cannot unpack: {exc}") from None
    try:
        return _check(path, folder, system)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


def _check(path: Path, folder: Path, system: ssd.SystemStructure) -> Rig:
    from fmpy import read_model_description

    where = path.name
    fmus, versions, variables = {}, {}, {}
    for comp in system.components:
        fmu = folder / _norm(comp.source)
        try:
            md = read_model_description(str(fmu), validate=False)
        except Exception as exc:  # fmpy lets zipfile's, lxml's and its own errors out
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise SspError(f"{where}: component {comp.name!r}: {comp.source} is not an FMU: {first}") from None
        if md.coSimulation is None:
            raise SspError(f"{where}: component {comp.name!r}: {comp.source} has no co-simulation interface")
        fmus[comp.name], versions[comp.name] = fmu, md.fmiVersion
        variables[comp.name] = {v.name: v for v in md.modelVariables}
        for c in comp.connectors:
            var = variables[comp.name].get(c.name)
            if var is None:
                raise SspError(f"{where}: component {comp.name!r}: connector {c.name!r} is not a variable of "
                               f"{comp.source}")
            if c.kind in ("input", "output") and var.causality != c.kind:
                raise SspError(f"{where}: component {comp.name!r}: connector {c.name!r} is an {c.kind} in the SSD, "
                               f"the FMU's variable is a {var.causality}")
    _check_connections(where, system)
    parameters: dict[str, dict[str, ssv.Value]] = {}
    for comp in system.components:
        values: dict[str, ssv.Value] = {}
        for b in comp.bindings:
            name = _norm(b)
            try:
                ps = ssv.parse((folder / name).read_bytes(), f"{where}: {name}")
            except ssd.SsdError as exc:
                raise SspError(str(exc)) from None
            for pname, value in ps.values.items():
                _check_parameter(f"{where}: {name}", comp.name, variables[comp.name], pname, value)
            values.update(ps.values)
        parameters[comp.name] = values
    for comp in system.components:  # the FMU's own checks of the bound values (ranges it keeps in code)
        problem = trial_initialise(fmus[comp.name], folder / "unpacked" / comp.name, comp.name,
                                   variables[comp.name], parameters[comp.name])
        if problem is not None:
            raise SspError(f"{where}: component {comp.name!r} refuses its bound values: {problem}")
    meta = None
    rig_json = folder / RIG_FILE
    if rig_json.is_file():
        try:
            meta = json.loads(rig_json.read_text())
        except (UnicodeDecodeError, ValueError) as exc:
            raise SspError(f"{where}: {RIG_FILE} is not JSON: {exc}") from None
        if not isinstance(meta, dict) or meta.get("format") != RIG_FORMAT:
            raise SspError(f"{where}: {RIG_FILE}: not a toast rig description (format {RIG_FORMAT!r} expected)")
    return Rig(path, folder, system, fmus, versions, variables, parameters, meta)


def _check_connections(where: str, system: ssd.SystemStructure) -> None:
    """Both ends of every connection exist: the element (a component, or the system itself) and
    its declared connector; the ends go output -> input."""
    for c in system.connections:
        ends = []
        for element, connector, role in ((c.start_element, c.start_connector, "start"),
                                         (c.end_element, c.end_connector, "end")):
            if element is None:
                conn = next((x for x in system.system_connectors if x.name == connector), None)
                owner = f"the system {system.system!r}"
            else:
                comp = system.component(element)
                if comp is None:
                    raise SspError(f"{where}: connection {_conn(c)}: no component {element!r}")
                conn = comp.connector(connector)
                owner = f"component {element!r}"
            if conn is None:
                raise SspError(f"{where}: connection {_conn(c)}: {owner} has no connector {connector!r}")
            ends.append((element, conn, role))
        (se, sc, _), (ee, ec, _) = ends
        if se is not None and sc.kind not in ("output", "inout", "parameter", "calculatedParameter"):
            raise SspError(f"{where}: connection {_conn(c)}: starts at an {sc.kind}")
        if ee is not None and ec.kind not in ("input", "inout", "parameter"):
            raise SspError(f"{where}: connection {_conn(c)}: ends at an {ec.kind}")


def _conn(c: ssd.Connection) -> str:
    return f"{c.start_element or '.'}.{c.start_connector} -> {c.end_element or '.'}.{c.end_connector}"


def _check_parameter(where: str, comp: str, variables: dict[str, Any], name: str, value: ssv.Value) -> None:
    """A bound value fits its FMU variable: it exists, is settable, has the type, lies in [min, max]."""
    var = variables.get(name)
    if var is None:
        raise SspError(f"{where}: parameter {name!r}: component {comp!r} has no such variable")
    if var.causality not in ("parameter", "input") or var.variability == "constant":
        raise SspError(f"{where}: parameter {name!r}: component {comp!r}'s variable is a {var.variability} "
                       f"{var.causality}, not settable")
    want = _SSV_FOR.get(var.type)
    have = ssv.ssv_type(value)
    if want is None or have != want and not (want == "Real" and have == "Integer"):
        raise SspError(f"{where}: parameter {name!r} is an ssv:{have}, the FMU's variable is {var.type}")
    if want in ("Real", "Integer"):
        x = float(value)
        if not math.isfinite(x):
            raise SspError(f"{where}: parameter {name!r} = {value!r} is not finite")
        lo, hi = _bound(var.min), _bound(var.max)
        if lo is not None and x < lo or hi is not None and x > hi:
            raise SspError(f"{where}: parameter {name!r} = {value!r} is outside the FMU's range "
                           f"[{var.min if lo is not None else '-inf'}, {var.max if hi is not None else 'inf'}]")


def _bound(raw: Any) -> float | None:
    if raw is None:
        return None
    try:
        return float(raw)
    except (TypeError, ValueError):
        return None


def trial_initialise(fmu: Path, folder: Path, name: str, variables: dict[str, Any],
                     values: dict[str, ssv.Value]) -> str | None:
    """Instantiate the FMU, set the values, initialise it and free it: None when it accepts them,
    else its first error message (or the failing call). Why: an FMU checks some parameters only
    in code (the controller FMU's sample count, its feedback kind), at exitInitializationMode."""
    import contextlib
    import io

    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)

    messages: list[str] = []
    printed = io.StringIO()  # fmpy's FMI 2 logger prints "[ERROR] message"
    with contextlib.redirect_stdout(printed):
        problem = _trial(fmu, md, folder, name, variables, values, messages)
    for line in printed.getvalue().splitlines():
        if line.startswith(("[ERROR] ", "[FATAL] ")):
            messages.append(line.split("] ", 1)[1].strip())
    if problem is None:
        return None
    return messages[0] if messages else problem


def _trial(fmu: Path, md: Any, folder: Path, name: str, variables: dict[str, Any], values: dict[str, ssv.Value],
           messages: list[str]) -> str | None:
    from fmpy import extract

    extract(str(fmu), str(folder))
    kw = dict(guid=md.guid, unzipDirectory=str(folder), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName=name)
    try:
        if md.fmiVersion.startswith("2"):
            f, setters = _fmi2_instance(kw, messages)
        else:
            f, setters = _fmi3_instance(kw, messages)
    except Exception as exc:  # an FMU whose binary does not load or instantiate
        return f"cannot instantiate it: {str(exc).strip() or type(exc).__name__}"
    try:
        for pname, value in values.items():
            setters[_SSV_FOR[variables[pname].type]]([variables[pname].valueReference], value)
        if md.fmiVersion.startswith("2"):
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
        else:
            f.enterInitializationMode(startTime=0.0)
        f.exitInitializationMode()
        return None
    except Exception as exc:  # fmpy's FMICallException: the FMU said Error
        return f"{str(exc).strip() or type(exc).__name__}"
    finally:
        try:
            f.terminate()
        except Exception:  # an instance that failed to initialise may refuse terminate
            pass
        f.freeInstance()
        shutil.rmtree(folder, ignore_errors=True)


def _setters(f: Any, real: str, integer: str) -> dict[str, Any]:
    return {"Real": lambda vr, v: getattr(f, real)(vr, [float(v)]),
            "Integer": lambda vr, v: getattr(f, integer)(vr, [int(v)]),
            "Boolean": lambda vr, v: f.setBoolean(vr, [bool(v)]),
            "String": lambda vr, v: f.setString(vr, [str(v)])}


def _fmi2_instance(kw: dict[str, Any], messages: list[str]) -> tuple[Any, dict[str, Any]]:
    """An FMI 2 instance with fmpy's own callbacks (their logger proxy formats the FMU's varargs
    messages; a second proxied logger would replace fmpy's process-wide one): the messages are
    printed by fmpy to sys.stdout, which trial_initialise captures."""
    from fmpy.fmi2 import FMU2Slave

    f = FMU2Slave(**kw)
    f.instantiate(loggingOn=False)
    return f, _setters(f, "setReal", "setInteger")


def _fmi3_instance(kw: dict[str, Any], messages: list[str]) -> tuple[Any, dict[str, Any]]:
    from fmpy.fmi3 import FMU3Slave

    def log(_env: Any, status: int, _cat: bytes, message: bytes) -> None:
        if status >= 3:  # fmi3Error, fmi3Fatal
            messages.append(message.decode("utf-8", "replace").strip())

    f = FMU3Slave(**kw)
    f.instantiate(logMessage=log)
    return f, _setters(f, "setFloat64", "setInt32")
