"""The controller unit exported as an FMI 3.0 co-simulation FMU (pythonfmu3).

``interface.py`` names the FMU's variables per plant (inputs = measured states, outputs = actions and
internals, parameters = the controller configuration); ``slave.py`` is the pythonfmu3 slave script
that goes into the FMU; ``builder.py`` assembles and checks the FMU. The package never imports the
SIL engine (``scenarios``).
"""
