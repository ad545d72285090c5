"""A small disk for the tests of what happens when one fills up: a tmpfs, mounted as root."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest


def small_tmpfs(folder: Path, size: str) -> Path:
    """``folder`` (made) with a tmpfs of ``size`` (``64m``, ``128k``) mounted on it; the test
    skips, saying why, where that cannot be done. The caller unmounts it (``umount -l``)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    folder.mkdir(parents=True, exist_ok=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs CAP_SYS_ADMIN)")
    return folder
