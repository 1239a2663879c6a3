"""Runs, grids and reports logged to MLflow."""
