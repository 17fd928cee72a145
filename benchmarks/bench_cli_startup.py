"""How long a person waits for ``hipfrac --help`` (issue "Fast where a person waits", start-up part).

Run:  .venv/bin/python benchmarks/bench_cli_startup.py [--repeat 5] [--all]

Times, in fresh interpreters of the same Python, ``python -c pass`` (the
floor: the interpreter and ``site``), ``import hipfrac_core``, ``python -m
hipfrac_core.cli --help`` and each subcommand's ``--help`` (``--all``: every
nested one too, e.g. ``qa queue``), round-robin so that a busy machine
slows all rows alike, and prints the median of ``--repeat`` runs (default
5), the excess over ``python -c pass``, the number of modules imported
(``-X importtime`` lines) and whether the wall time meets the 0.3 s target.
``tests/test_public_api.py`` checks the behaviour behind the numbers (no
numerical stack is imported); this only measures.

Results (2026-12-21, 2 cores shared with a running test suite, Python
3.11.7, median of 5): before (main at 56de71d) -- every ``--help``
imported numpy and SQLAlchemy through ``cli/history.py`` (421 modules,
0.51-0.70 s; ``fall --help`` also the dynamics, 882 modules, 1.17 s);
after (this branch) -- ``hipfrac --help`` and every subcommand's
``--help`` import 107 modules, 0.13-0.16 s wall, 0.08-0.11 s over
``python -c pass``; ``import hipfrac_core`` +0.01 s.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

TARGET_S = 0.3


def _commands(all_nested: bool) -> list[tuple[str, list[str]]]:
    import argparse as ap

    from hipfrac_core.cli import build_parser

    def walk(parser, path):
        out, seen = [], set()
        for action in parser._actions:
            if isinstance(action, ap._SubParsersAction):
                for name, sub in action.choices.items():
                    if id(sub) in seen:  # an alias (phantom whole_body) of a parser already listed
                        continue
                    seen.add(id(sub))
                    out.append((*path, name))
                    if all_nested:
                        out += walk(sub, (*path, name))
        return out

    py = [sys.executable]
    rows = [("python -c pass", py + ["-c", "pass"]),
            ("import hipfrac_core", py + ["-c", "import hipfrac_core"]),
            ("hipfrac --help", py + ["-m", "hipfrac_core.cli", "--help"])]
    rows += [(f"hipfrac {' '.join(c)} --help", py + ["-m", "hipfrac_core.cli", *c, "--help"])
             for c in walk(build_parser(), ())]
    return rows


def _once(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def _modules(argv: list[str]) -> int:
    p = subprocess.run([argv[0], "-X", "importtime", *argv[1:]], stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True, check=True)
    return sum(1 for line in p.stderr.splitlines() if line.startswith("import time:") and "|" in line) - 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--all", action="store_true", help="also every nested subcommand (qa queue, phantom hip ...)")
    a = ap.parse_args()
    rows = _commands(a.all)
    times: dict[str, list[float]] = {name: [] for name, _ in rows}
    for argv in (argv for _, argv in rows):  # warm the file cache once
        _once(argv)
    for _ in range(a.repeat):
        for name, argv in rows:
            times[name].append(_once(argv))
    base = statistics.median(times["python -c pass"])
    width = max(len(n) for n, _ in rows)
    print(f"{'command':{width}s}  median s  over python  modules  target {TARGET_S} s")
    print(f"{'-' * width}  --------  -----------  -------  ------------")
    for name, argv in rows:
        med = statistics.median(times[name])
        ok = "ok" if med <= TARGET_S else "SLOW"
        print(f"{name:{width}s}  {med:8.3f}  {med - base:+11.3f}  {_modules(argv):7d}  {ok}")
    print(f"\n{sys.executable}, median of {a.repeat} runs each, round-robin")


if __name__ == "__main__":
    main()
