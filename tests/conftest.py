"""Shared pytest configuration: the SIL scenario plugin (`run` fixture, scenarios/pytest_plugin.py)."""
pytest_plugins = ["scenarios.pytest_plugin"]
