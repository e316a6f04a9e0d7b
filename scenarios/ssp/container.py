"""An SSP package as one FMU built by FMU Manipulation Toolbox (``toast ssp container RIG.ssp``).

Why through the toolbox's JSON description, not its SSP reader: the toolbox 2.0's SSP import is
marked alpha and, on our packages, ignores the ParameterBindings (the pendulum would start at the
FMU's start value, not hanging) and exposes no outputs unless the SSD has system-level connectors
(which libcosim rejects), and reads ``-sequential`` from the command line only. The JSON carries
everything the SSD and the .ssv files say: the FMUs, the connections as links, the bound values as
start values, the plant's outputs as the container's outputs, and the scheduling. ``sequential``
steps the FMUs in the given order (controller first, then plant: our engine's same-step loop);
the default (parallel) passes every value one step late, as libcosim does.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from scenarios.errors import UsageError
from scenarios.ssp.archive import Rig


def description(rig: Rig, order: list[str], sequential: bool, outputs: list[tuple[str, str]]) -> dict:
    """The toolbox's JSON description of the rig (FMU files named ``<component>.fmu``)."""
    sys_ = rig.system
    fmu = {c: f"{c}.fmu" for c in order}
    start = []
    for comp in order:
        for name, value in rig.parameters.get(comp, {}).items():
            text = ("1" if value else "0") if isinstance(value, bool) else repr(value) if isinstance(value, float) \
                else str(value)
            start.append([fmu[comp], name, text])
    return {"name": f"{sys_.name}.fmu", "step_size": sys_.step_size, "sequential": sequential,
            "auto_link": False, "auto_input": False, "auto_output": False,
            "fmu": [fmu[c] for c in order],
            "link": [[fmu[c.start_element], c.start_connector, fmu[c.end_element], c.end_connector]
                     for c in sys_.connections if c.start_element is not None and c.end_element is not None],
            "output": [[fmu[comp], port, port] for comp, port in outputs],
            "start": start}


def build_container(rig: Rig, out: Path, *, sequential: bool = True, controller: str = "controller",
                    fmi_version: int = 2) -> Path:
    """The container FMU at ``out``: the controller then the plant, their bound values as start
    values, every plant output exposed under its own name."""
    try:
        from fmu_manipulation_toolbox.assembly import Assembly
    except ImportError:
        raise UsageError("toast ssp container needs FMU Manipulation Toolbox (pip install "
                         "fmu-manipulation-toolbox)") from None
    names = [c.name for c in rig.system.components]
    if controller not in names:
        raise UsageError(f"{rig.path.name}: no component {controller!r}")
    order = [controller] + [n for n in names if n != controller]
    outputs = [(c.name, k.name) for c in rig.system.components if c.name != controller
               for k in c.connectors if k.kind == "output"]
    out = Path(out)
    if out.suffix != ".fmu":
        raise UsageError(f"--out {out}: the container's name must end in .fmu")
    with tempfile.TemporaryDirectory(prefix="toast_container_") as tmp:
        folder = Path(tmp)
        for comp in order:
            shutil.copyfile(rig.fmus[comp], folder / f"{comp}.fmu")
        desc = description(rig, order, sequential, outputs)
        desc["name"] = out.name
        (folder / "rig.json").write_text(json.dumps(desc, indent=1))
        try:
            assembly = Assembly("rig.json", fmu_directory=folder, default_step_size=rig.system.step_size)
            assembly.make_fmu(fmi_version=fmi_version)
        except Exception as exc:  # the toolbox raises its own AssemblyError / FMUContainerError and others
            raise UsageError(f"{rig.path.name}: FMU Manipulation Toolbox could not build the container: "
                             f"{str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}") \
                from None
        built = folder / out.name
        if not built.is_file():
            raise UsageError(f"{rig.path.name}: FMU Manipulation Toolbox wrote no {out.name}")
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(built, out)
    return out
