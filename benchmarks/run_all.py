"""Run every ``benchmarks/bench_*.py`` script in turn (``make bench``).

    .venv/bin/python benchmarks/run_all.py            # full benchmarks (long: tens of minutes)
    .venv/bin/python benchmarks/run_all.py --quick    # reduced versions, where a script has one
    .venv/bin/python benchmarks/run_all.py -k placement   # only scripts whose name contains it
    .venv/bin/python benchmarks/run_all.py --quick -x sweeps   # skip scripts matching "sweeps"

``--quick`` is passed to a script only if its ``--help`` mentions it (a script without it runs
in full even under ``--quick``: exclude it with ``-x``). Each script runs with this
interpreter in its own process; its output goes straight to the terminal (and to ``--log``
if given). The load average is printed before and after each script, since timings on a shared
2-core machine mean little without it. Exit status: the number of scripts that failed (0 = all
passed), capped at 125.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from common import load  # noqa: E402


def accepts_quick(script: Path) -> bool:
    try:
        out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True,
                             text=True, timeout=120, cwd=HERE.parent)
    except subprocess.TimeoutExpired:
        return False
    return out.returncode == 0 and "--quick" in out.stdout


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="run every benchmarks/bench_*.py")
    ap.add_argument("--quick", action="store_true", help="pass --quick to scripts that take it")
    ap.add_argument("-k", dest="pattern", default="", help="only scripts whose name contains this")
    ap.add_argument("-x", dest="exclude", action="append", default=[],
                    help="skip scripts whose name contains this (repeatable)")
    ap.add_argument("--log", type=Path, help="also append all output to this file")
    ap.add_argument("--list", action="store_true", help="list the scripts and exit")
    args = ap.parse_args(argv)
    scripts = sorted(p for p in HERE.glob("bench_*.py") if args.pattern in p.stem
                     and not any(x in p.stem for x in args.exclude))
    if args.list:
        print("\n".join(p.name for p in scripts))
        return 0
    if not scripts:
        print(f"no benchmarks/bench_*.py matching {args.pattern!r}", file=sys.stderr)
        return 1
    env = dict(os.environ, ISAC_NO_PROGRESS=os.environ.get("ISAC_NO_PROGRESS", "1"))
    logf = args.log.open("a") if args.log else None
    failed, summary = [], []

    def emit(text: str) -> None:
        print(text, flush=True)
        if logf:
            logf.write(text + "\n")
            logf.flush()

    emit(f"# run_all: {len(scripts)} scripts{' (--quick)' if args.quick else ''}, "
         f"{os.cpu_count()} cores, load {load()}, {time.strftime('%Y-%m-%d %H:%M:%S')}")
    for script in scripts:
        cmd = [sys.executable, str(script)]
        if args.quick and accepts_quick(script):
            cmd.append("--quick")
        emit(f"\n## {script.name} ({' '.join(cmd[1:])}) - load {load()}")
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=HERE.parent, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, bufsize=1)
        assert proc.stdout is not None
        for line in proc.stdout:
            emit(line.rstrip("\n"))
        rc = proc.wait()
        dt = time.perf_counter() - t0
        summary.append(f"{script.name}: {'ok' if rc == 0 else f'FAILED (exit {rc})'} "
                       f"in {dt:.0f} s, load after {load()}")
        emit(f"## {summary[-1]}")
        if rc != 0:
            failed.append(script.name)
    emit("\n# summary\n" + "\n".join(summary))
    if logf:
        logf.close()
    return min(len(failed), 125)


if __name__ == "__main__":
    raise SystemExit(main())
