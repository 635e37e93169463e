"""drive package."""
