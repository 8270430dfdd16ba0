"""Helpers shared by the benchmark scripts: load average and CPU time including pool workers."""

from __future__ import annotations

import os
import resource


def load() -> str:
    """The 1/5/15-minute load average as ``a/b/c``."""
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def _live_children_cpu_s() -> float:
    """CPU time of the worker processes of the kept pools (``isac_mission.parallel``).

    They stay alive between calls, so ``RUSAGE_CHILDREN`` (finished children only) misses them;
    ``/proc/PID/stat`` fields 14 and 15 (utime, stime in clock ticks) have it.
    """
    from isac_mission.parallel import worker_pids
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in worker_pids():
        try:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def cpu_s() -> float:
    """CPU time (user + system) of this process, its finished children and live pool workers."""
    a = resource.getrusage(resource.RUSAGE_SELF)
    b = resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime + _live_children_cpu_s()


def provenance() -> str:
    """Commit and the package files modified in the working tree."""
    import subprocess
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "isac_mission"], cwd=root,
                               capture_output=True, text=True).stdout.split("\n")
        dirty = [line[3:] for line in dirty if line.strip()]
    except OSError:
        return "git unavailable"
    return f"commit {head}" + (f", modified: {', '.join(dirty)}" if dirty else ", clean")
