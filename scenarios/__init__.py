"""The SIL engine: master loop, CAN bus and adapters, supervision, recorder, scenario files, CLI."""
