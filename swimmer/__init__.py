"""swimmer package."""
