"""Helpers for tests that drive a render in another process."""

from pathlib import Path


def catches(pid: int, signum: int) -> bool:
    """Whether the process has a handler of its own for `signum` (Linux /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    for line in status.splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False
