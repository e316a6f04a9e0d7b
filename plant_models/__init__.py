"""Python side of the plant models: FMU locations, variables, reference equations, wind, track."""
