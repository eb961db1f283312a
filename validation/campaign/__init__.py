"""The campaign runner: sweeps expanded into runs, one folder per run digest, executors, the manifest."""

from .manifest import read_manifest, write_manifest
from .runner import execute_run, refresh_manifest, run_campaign, run_dir, run_lock

__all__ = ["execute_run", "read_manifest", "refresh_manifest", "run_campaign", "run_dir", "run_lock", "write_manifest"]
