"""Validation stage: references, metrics, the configuration grid and reports."""
