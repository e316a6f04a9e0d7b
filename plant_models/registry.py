"""The plant registry: each plant described once, in its own module (``plant_models/<plant>.py``
defines ``PLANT = PlantSpec(...)``), and found here by name.

Why one description: the engine, the scenario parser, the controller builder, the controller FMU
export, training and the Foxglove scene all need the same facts about a plant (its variable
names and order, bounds, targets, the paper's weights, its SMPPI settings, its cost). A plant
module states them once; adding a plant is its FMU folder (``fmu_src/<model>/``), its plant module,
its DBC messages and its scenario files.

The description is data plus references to code: the controller-side factories (running cost,
neural-model spec, training task, start action) are given as ``"module:attribute"`` strings (or
callables, for a plant registered at run time), so this package imports neither torch nor the
controller package; ``toast_controller.factories.resolve`` resolves them.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np


#: The built-in plants' modules, imported on first use (each defines ``PLANT``).
BUILTIN_MODULES = ("plant_models.pendulum", "plant_models.cartpole", "plant_models.vehicle")


@dataclass(frozen=True)
class SceneSpec:
    """How the Foxglove scene draws the plant: ``pole`` (a pole on a pivot, on a cart when
    ``cart_state`` names the cart position) or ``vehicle`` (the race track and the car)."""

    kind: str = "pole"
    angle_state: str = "theta"  # pole: the state holding the pole angle (0 upright)
    cart_state: str | None = None  # pole: the state holding the cart position (None: fixed pivot)
    pole_length: float = 1.0  # m


@dataclass(frozen=True)
class PlantSpec:
    """Everything the project knows about one plant (module docstring)."""

    name: str  # the scenario files' ``plant.model``
    fmu_model: str  # the FMU's model identifier (fmu_src/<folder>/model.toml)
    states: tuple[str, ...]  # the controller's state vector: FMU output names, in the model's order
    actions: tuple[str, ...]  # the controller's action vector: FMU input names
    model_states: tuple[str, ...]  # the neural model's names for the same states (same order)
    model_actions: tuple[str, ...]  # the neural model's names for the same actions
    angle_states: tuple[int, ...]  # indices of angles (wrapped in errors and costs)
    action_bounds: tuple[tuple[float, float], ...]
    targets: Mapping[str, tuple[float, ...] | None]  # task -> target state (None: no target posture)
    cost_weights: tuple[float, ...]  # diagonal state cost of the metrics (the paper's), per state
    paper_Q: tuple[float, ...]  # TOAST's state weight (diagonal), the paper's value
    paper_R: tuple[float, ...]  # TOAST's action weight (diagonal)
    smppi: Mapping[str, Any]  # SMPPIConfig fields the plant's controller starts from
    running_cost: str | Callable[..., Any]  # factory(CostContext) -> SMPPI running cost
    model_spec: str | Callable[..., Any]  # factory(dt=, hidden=, [history=]) -> NeuralModelSpec
    default_signals: Mapping[str, str]  # "<unit>.<variable>" -> "<Message>.<signal>" (the DBC's)
    default_tolerance: Mapping[str, float] = field(default_factory=dict)  # pass: |x - target| at the end
    model_history: int | None = 1  # history length a model file must have (None: any)
    training_task: str | Callable[..., Any] | None = None  # factory(dt=, hidden=) -> OnlineTask
    initial_action: str | Callable[..., Any] | None = None  # x0 -> SMPPI's start actions (None: zeros)
    wind_input: str | None = "wind_speed"  # FMU input the wind profile drives (None: no wind)
    monitor_outputs: tuple[str, ...] = ()  # further FMU outputs the engine reads (not sent on CAN)
    scene: SceneSpec = field(default_factory=SceneSpec)
    dbc: str | None = None  # the DBC with the plant's messages; None: the project's (scenarios/dbc/toast.dbc)
    fmu_folder: str | None = None  # FMU sources outside fmu_src/ (model.toml + *.c); None: fmu_src/

    def fmu_variables(self) -> list[dict]:
        """The FMU's variables as its model.toml declares them (name, causality, start, min, ...)."""
        from plant_models import fmu_build

        if self.fmu_folder is not None:
            return fmu_build.variables_of(Path(self.fmu_folder) / "model.toml")
        return fmu_build.spec_variables(self.fmu_model)

    def fmu(self, fmi_version: int = 3) -> Path:
        """The plant's built FMU (built on demand: fmu_src/ models, or the plant's own folder)."""
        from plant_models import fmu_build

        if self.fmu_folder is not None:
            return fmu_build.ensure_folder_fmu(Path(self.fmu_folder), fmi_version)
        return fmu_build.ensure_fmu(self.fmu_model, fmi_version)

    def __post_init__(self) -> None:
        n, m = len(self.states), len(self.actions)
        for what, size, want in (("model_states", len(self.model_states), n), ("cost_weights", len(self.cost_weights), n),
                                 ("paper_Q", len(self.paper_Q), n), ("model_actions", len(self.model_actions), m),
                                 ("action_bounds", len(self.action_bounds), m), ("paper_R", len(self.paper_R), m)):
            if size != want:
                raise ValueError(f"plant {self.name!r}: {what} has {size} entries, expected {want}")
        if not self.targets:
            raise ValueError(f"plant {self.name!r}: needs at least one task in targets")
        for task, target in self.targets.items():
            if target is not None and len(target) != n:
                raise ValueError(f"plant {self.name!r}: target of task {task!r} has {len(target)} entries, expected {n}")
        for i in self.angle_states:
            if not 0 <= i < n:
                raise ValueError(f"plant {self.name!r}: angle index {i} outside the {n} states")
        for lo, hi in self.action_bounds:
            if not lo < hi:
                raise ValueError(f"plant {self.name!r}: action bound ({lo}, {hi}) is empty")

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.actions)

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(self.targets)

    def target(self, task: str) -> np.ndarray:
        """The task's target state (zeros for a task without a target posture)."""
        t = self.targets[task]
        return np.zeros(self.n) if t is None else np.asarray(t, dtype=float)

    def has_target(self, task: str) -> bool:
        return self.targets[task] is not None


_REGISTRY: dict[str, PlantSpec] = {}
_builtins_loaded = False


def _load_builtins() -> None:
    global _builtins_loaded
    if not _builtins_loaded:
        _builtins_loaded = True
        for module in BUILTIN_MODULES:
            register(importlib.import_module(module).PLANT, replace=True)


def register(spec: PlantSpec, *, replace: bool = False) -> PlantSpec:
    """Add a plant (a plugin's or a test's); a second plant of the same name needs ``replace``."""
    if not isinstance(spec, PlantSpec):
        raise TypeError(f"register: expected a PlantSpec, got {type(spec).__name__}")
    if not replace and spec.name in _REGISTRY and _REGISTRY[spec.name] is not spec:
        raise ValueError(f"plant {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    _load_builtins()
    _REGISTRY.pop(name, None)


def plant(name: str) -> PlantSpec:
    """The registered plant of that name (ValueError naming the known ones otherwise)."""
    _load_builtins()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r} (known: {', '.join(_REGISTRY)})") from None


def plant_names() -> tuple[str, ...]:
    _load_builtins()
    return tuple(_REGISTRY)


def all_tasks() -> tuple[str, ...]:
    """Every task some registered plant has, in registration order."""
    out: list[str] = []
    for name in plant_names():
        out += [t for t in _REGISTRY[name].tasks if t not in out]
    return tuple(out)
