"""Python side of the plant models: FMU locations, variables, reference equations, wind, track."""
from plant_models.fmu_build import build_fmus, ensure_fmu  # noqa: F401  (FMUs built on demand)
