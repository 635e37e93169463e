"""Subcommands of the `fleetmap` CLI that belong to the merge side."""
