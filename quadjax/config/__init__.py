"""Scenario and study files: the YAML schema (derived from the model's declarations) and loaders."""
