"""Prefect flows and deployments: the wiring of the steps, nothing the steps compute."""
