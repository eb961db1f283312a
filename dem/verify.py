"""DEM verification suite behind ``sandswim verify`` (filled in below; see CHECKS)."""

CHECKS = {}


def run_checks(only=None) -> list[dict]:
    """Run the checks (all, or those whose name contains ``only``); each returns
    {name, measured, expected, tolerance, unit, passed}."""
    return []
