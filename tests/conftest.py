"""Shared fixtures. Progress bars are off in tests; scenarios are loaded once per session."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("ISAC_NO_PROGRESS", "1")
# The interrupt tests send SIGINT to console scripts started from here. A runner that starts
# pytest in the background (SIGINT ignored) would pass the ignore on to them, and Python keeps an
# inherited SIG_IGN instead of raising KeyboardInterrupt; a handled SIGINT here reaches children
# as the default, so they behave as started from a terminal.
signal.signal(signal.SIGINT, signal.default_int_handler)
# Every module that imports pymavlink must see MAVLink 2 first.
os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


@pytest.fixture(scope="session")
def quick():
    from isac_mission import load_scenario
    return load_scenario(MISSIONS / "quick.toml")


@pytest.fixture(scope="session")
def paper():
    from isac_mission import load_scenario
    return load_scenario(MISSIONS / "paper.toml")


@pytest.fixture(scope="session")
def quick_toml() -> dict:
    import tomllib
    return tomllib.loads((MISSIONS / "quick.toml").read_text())


#: The installed console script (the one users run), next to this interpreter.
ISAC_MISSION = Path(sys.executable).with_name("isac-mission")


def one_error_line(r: subprocess.CompletedProcess) -> str:
    """The single ``error: ...`` line of a failed run (and no traceback anywhere)."""
    assert "Traceback" not in r.stderr + r.stdout, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: "), r.stderr
    return lines[0]


def run_isac_mission(*args, timeout: float = 600, cwd: Path = ROOT, **kw) -> subprocess.CompletedProcess:
    """``isac-mission ARGS`` in a subprocess (progress bars off), output captured as text."""
    env = dict(os.environ, ISAC_NO_PROGRESS="1")
    return subprocess.run([str(ISAC_MISSION), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env, **kw)


@pytest.fixture(scope="session")
def quick_plan_dir(tmp_path_factory) -> Path:
    """``isac-mission plan missions/quick.toml`` (mobile ISAC, the defaults) run once per session:
    the ``mission.plan`` / ``mission.waypoints`` / ``solution.npz`` a user gets."""
    out = tmp_path_factory.mktemp("quick-plan")
    r = run_isac_mission("plan", MISSIONS / "quick.toml", "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture
def sca_attempts_seen(monkeypatch):
    """The conic solver attempts of every fast-method SCA step the test solves, in order
    (``fast.solve_checked`` recorded)."""
    from isac_mission import conic
    from isac_mission.beams import fast

    seen = []
    real = fast.solve_checked

    def recording(problem, what, attempts=conic.SOLVER_ATTEMPTS):
        seen.append(attempts)
        return real(problem, what, attempts)

    monkeypatch.setattr(fast, "solve_checked", recording)
    return seen
