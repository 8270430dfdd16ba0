"""Bad scenario files through the real CLI (issue 15): how each case of tests/scenario_cases.py
ends under ``isac-mission check``, and the load time of the largest files.

Prints a markdown table per category (cases, exit 2 with one line, exit 0, anything else) and
the load time of files up to MAX_SCENARIO_BYTES. Usage:
``.venv/bin/python benchmarks/bench_scenario_input.py [--large-only]`` (about 13 minutes on a
loaded 2-core machine: one process per case; ``--large-only`` times the large files only).
"""

from __future__ import annotations

import collections
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from isac_mission import ScenarioError, load_scenario  # noqa: E402
from isac_mission.model import scenario as S  # noqa: E402
from scenario_cases import CASES, to_toml  # noqa: E402


def run_check(path: Path) -> tuple[int, str, float]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "isac_mission.cli", "check", str(path), "--workers", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, ISAC_NO_PROGRESS="1"))
    return r.returncode, r.stderr, time.perf_counter() - t0


def large_files(base: dict) -> dict[str, bytes]:
    """Files just under MAX_SCENARIO_BYTES: many users, many points, a valid file padded."""
    users = dict(base, users=[{"position_m": [500.0, 300.0]}] * 15_000)
    points = dict(base, sensing={"points_m": [[500.0, 600.0]] * 30_000})
    valid = to_toml(base)
    padded = valid + "#" * (S.MAX_SCENARIO_BYTES - len(valid.encode()) - 1) + "\n"
    at_limit = dict(base, sensing={"points_m": [[500.0 + 0.001 * i, 600.0]
                                                for i in range(S.MAX_SENSING_POINTS)]})
    return {f"{S.MAX_SENSING_POINTS} sensing points (accepted)": to_toml(at_limit).encode(),
            "15000 users (refused)": to_toml(users).encode(),
            "30000 sensing points (refused)": to_toml(points).encode(),
            "valid file padded to MAX_SCENARIO_BYTES (accepted)": padded.encode()}


def main() -> None:
    base = tomllib.loads((ROOT / "missions" / "quick.toml").read_text())
    outcome: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    odd = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in ([] if "--large-only" in sys.argv else CASES):
            path = Path(tmp) / "s.toml"
            path.write_bytes(case.content(base))
            if not case.plannable:
                load_scenario(path)
                outcome[case.category]["loaded only"] += 1
                continue
            code, err, _ = run_check(path)
            lines = err.strip().splitlines()
            if "Traceback" in err:
                kind = "other"
            elif case.field is not None:
                ok = code == 2 and len(lines) == 1 and case.field in lines[0]
                kind = "exit 2, one line naming the field" if ok else "other"
            else:
                kind = "exit 0 (valid)" if code == 0 else "other"
            if kind == "other":
                odd.append((case.label, code, err[-300:]))
            outcome[case.category][kind] += 1
        if outcome:
            print("| category | cases | exit 2, one line naming the field | exit 0 (valid) "
                  "| loaded, not planned | other |")
            print("|---|---|---|---|---|---|")
        for cat, c in outcome.items():
            print(f"| {cat} | {sum(c.values())} | {c['exit 2, one line naming the field']} | "
                  f"{c['exit 0 (valid)']} | {c['loaded only']} | {c['other']} |")
        for o in odd:
            print("OTHER:", o)
        print()
        for label, raw in large_files(base).items():
            path = Path(tmp) / "big.toml"
            path.write_bytes(raw)
            t0 = time.perf_counter()
            try:
                load_scenario(path)
                res = "accepted"
            except ScenarioError as exc:
                res = str(exc).split(": ", 1)[1][:80]
            print(f"{label}: {len(raw)} bytes, load_scenario {time.perf_counter() - t0:.2f} s -> {res}")


if __name__ == "__main__":
    main()
