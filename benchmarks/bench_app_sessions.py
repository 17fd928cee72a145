"""hipapp under many sessions: server memory, time to the demo, and how fast SIGTERM stops it.

Starts ``python -m hipapp.app`` (demo patient) on a free localhost port and measures, in this run:

1. memory (resident set of the server process, MB) at start, at the peak of
   ``--gets`` plain ``GET /`` requests (no browser: a session is created and
   never connected), and settled ``--settle`` s later;
2. ``--browsers`` browser sessions opened at once in Debian's chromium: for
   each, the time from navigation to the demo patient's FRIs on screen; then
   the pages are closed and memory is read again after ``--settle`` s;
3. the time from SIGTERM to the server's exit, idle and ``--term-after`` s into ``--browsers`` sessions
   opening at once;
4. beside the server's CPU, the CPU seconds the browsers (chromium's processes) and the harness (this script,
   Playwright's driver) spent until the last session showed its demo, and what all of it allows: on
   ``os.cpu_count()`` CPUs the last of the concurrent sessions cannot show its demo sooner than the total CPU
   divided by the CPUs, whatever the server does (the 'floor');

and, before that, how the 20 concurrent sessions fare under each way of serving them (``--modes``), each
on a server of its own started the same way: the event loop alone without sharing results between
sessions (as before issue 20's fix), the event loop with results shared between sessions of identical
inputs (``hipapp.state_cache``), and Panel's thread pool (``--threads N``).  A process per core
(Bokeh's ``num_procs``) was measured once and dropped: 2 processes were 1.11x slower than one with
shared results (each process computes and builds its own, on the same 2 cores), took 156 MB more,
and the forked children outlived their parent's SIGINT.  The table gives each mode's median and slowest time to the demo, the server's CPU
seconds and its processes' peak memory, with the ratio to the first mode measured in the same run.

Goals (issue 20): settled memory within 150 MB of the start, every one of 20
concurrent sessions shows the demo within 10 s on 2 cores, SIGTERM stops
the server within 5 s.  The figures are printed beside the goals; nothing is
asserted (these machines are noisy).

Main (or any other checkout) is compared in the same run with ``--baseline-tree /path/to/main`` and modes
named ``base-NAME`` (NAME served from that checkout); ``--rounds R`` runs the compared modes in turn R times.

Usage: ``.venv/bin/python benchmarks/bench_app_sessions.py [--gets 200] [--browsers 20] [--settle 60]
[--modes unshared,shared,threads4] [--memory-mode shared] [--baseline-tree DIR --modes base-shared,shared]
[--rounds 2] [--term-after 15]``
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "ui"))

import conftest  # noqa: E402
from conftest import CHROMIUM, AppServer  # noqa: E402


def rss_mb(pid: int) -> float:
    """Resident set size of process ``pid`` in MB (from /proc; 0 once it has exited)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


class Sampler:
    """The peak RSS of a process, sampled every 0.2 s in a thread."""

    def __init__(self, pid: int) -> None:
        self.pid, self.peak, self._stop = pid, rss_mb(pid), threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            self.peak = max(self.peak, rss_mb(self.pid))

    def stop(self) -> float:
        self._stop.set()
        self._t.join()
        return self.peak


def tree(pid: int) -> list[int]:
    """``pid`` and every process descended from it (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of ``pids`` (from /proc; exited ones count 0)."""
    total = 0.0
    for p in pids:
        try:
            f = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            pass
    return total


def comm(pid: int) -> str:
    """The command name of process ``pid`` (from /proc; "" once it has exited)."""
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


class CpuMeter:
    """CPU seconds spent by groups of this process's descendants while it runs, sampled every 0.25 s.

    Groups (by command name): ``browser`` (chromium and its renderers, GPU and utility processes) and
    ``harness`` (this Python process and Playwright's node driver, which poll the pages).  Each process counts
    from its first sample (or from its birth when it starts after the meter): what a process spends between
    its last sample and its exit is lost, so the pages are measured while they are still open.
    """

    def __init__(self) -> None:
        self._first: dict[int, float] = {}
        self._last: dict[int, float] = {}
        self._group: dict[int, str] = {}
        self._stop = threading.Event()
        self._sample(initial=True)
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _sample(self, initial: bool = False) -> None:
        for pid in tree(os.getpid()):
            name = comm(pid)
            group = (
                "browser" if name.startswith("chrom") else "harness" if pid == os.getpid() or name == "node" else None
            )
            if group is None:
                continue
            c = cpu_s([pid])
            if pid not in self._first:
                self._first[pid] = c if initial else 0.0
                self._group[pid] = group
            self._last[pid] = c

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            self._sample()

    def stop(self) -> dict[str, float]:
        """Stop sampling; CPU seconds per group since the meter started."""
        self._stop.set()
        self._t.join()
        self._sample()
        out = {"browser": 0.0, "harness": 0.0}
        for pid, c in self._last.items():
            out[self._group[pid]] += c - self._first[pid]
        return out


#: The ways of serving the sessions that are compared: name -> (hipapp arguments, what it is).
MODES = {
    "unshared": (["--no-shared-results"], "event loop, every session computes its demo (before)"),
    "eager": (["--eager-views"], "shared results, every step's view built at session start (before lazy views)"),
    "shared": ([], "event loop, results shared between identical cases"),
    "threads4": (["--threads", "4"], "shared results + Panel's thread pool (4 threads)"),
}


def start_server(name: str, args: list[str], tree: Path | None = None) -> AppServer:
    """``python -m hipapp.app ARGS`` as the tests start it, from this checkout or from ``tree`` (another one)."""
    tmp = Path(tempfile.mkdtemp(prefix=f"bench-{name}-"))
    if tree is None:
        return AppServer(tmp, extra_args=args, timeout=240)
    saved_repo, saved_path = conftest.REPO, os.environ.get("PYTHONPATH")
    conftest.REPO, os.environ["PYTHONPATH"] = tree, str(tree)  # cwd and import path of the server process only
    try:
        return AppServer(tmp, extra_args=args, timeout=240)
    finally:
        conftest.REPO = saved_repo
        if saved_path is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = saved_path


def mode_of(spec: str, baseline: Path | None) -> tuple[list[str], str, Path | None]:
    """``NAME`` (this checkout) or ``base-NAME`` (served from ``--baseline-tree``): arguments, words, tree."""
    base = spec.startswith("base-")
    args, words = MODES[spec[5:] if base else spec]
    if base and baseline is None:
        raise ValueError(f"mode {spec!r} needs --baseline-tree")
    return args, (f"{words}; served from {baseline}" if base else words), (baseline if base else None)


def compare_modes(modes: list[str], browsers: int, rounds: int = 1, baseline: Path | None = None) -> list[tuple]:
    """For each mode, on a fresh server: ``browsers`` concurrent sessions' times to the demo, CPU, memory.

    With ``rounds`` > 1 the modes are run in turn that many times (A B A B ...), so that a change in the
    machine's load during the run falls on every mode alike.
    """
    rows = []
    for r in range(rounds):
        for name in modes:
            args, words, tree = mode_of(name, baseline)
            load0 = os.getloadavg()[0]
            server = start_server(name, args, tree)
            try:
                time.sleep(2.0)
                pids = tree_of(server)
                c0 = cpu_s(pids)
                peak = [sum(rss_mb(p) for p in pids)]
                stop = threading.Event()

                def sample(srv: AppServer = server) -> None:
                    while not stop.wait(0.2):
                        peak[0] = max(peak[0], sum(rss_mb(p) for p in tree_of(srv)))

                th = threading.Thread(target=sample, daemon=True)
                th.start()
                t_demo, other = browser_sessions(server.url, browsers)
                stop.set()
                th.join()
                cpu = cpu_s(tree_of(server)) - c0
                load1 = os.getloadavg()[0]
                rows.append(
                    (
                        name,
                        r + 1,
                        words,
                        statistics.median(t_demo),
                        max(t_demo),
                        cpu,
                        other["browser"],
                        other["harness"],
                        peak[0],
                        sum(t == float("inf") for t in t_demo),
                        load0,
                        load1,
                    )
                )
                print(
                    f"  measured '{name}' (round {r + 1}): slowest session {max(t_demo):.1f} s, server CPU "
                    f"{cpu:.1f} s, browsers' CPU {other['browser']:.1f} s, load {load0:.1f} -> {load1:.1f}",
                    flush=True,
                )
            finally:
                server.stop()
    return rows


def tree_of(server: AppServer) -> list[int]:
    """The server process and its children (the ensemble process, meshcat)."""
    return tree(server.proc.pid)


def print_modes(compared: list[tuple], browsers: int) -> None:
    """The table of :func:`compare_modes`: each row's slowest session and server CPU as a ratio to the first
    mode's in the same round, the browsers' CPU beside the server's, and the load average around each row."""
    ncpu = os.cpu_count() or 1
    first = {}
    for row in compared:
        first.setdefault(row[1], row)
    print(f"load average (1, 5, 15 min): {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {ncpu} CPUs")
    print(
        f"{browsers} concurrent browser sessions, time from navigation to the demo's FRIs on screen "
        f"(ratios to the first mode of the same round; server CPU and peak memory include its child processes; "
        f"'floor' = (server + browsers + harness CPU) / {ncpu} CPUs, the earliest the last session could have "
        "been shown had nothing else run)"
    )
    print(
        f"{'mode':14s} {'rd':>2s} {'median s':>9s} {'max s':>7s} {'max ratio':>9s} {'srv CPU':>7s} "
        f"{'/sess':>5s} {'CPU ratio':>9s} {'brw CPU':>7s} {'/sess':>5s} {'harn':>5s} {'floor s':>7s} "
        f"{'peak MB':>7s} {'missed':>6s} {'load':>11s}  what"
    )
    for name, rd, words, med, mx, cpu, brw, harn, peak, missed, l0, l1 in compared:
        b = first[rd]
        floor = (cpu + brw + harn) / ncpu
        print(
            f"{name:14s} {rd:2d} {med:9.1f} {mx:7.1f} {mx / b[4]:9.2f} {cpu:7.1f} {cpu / browsers:5.2f} "
            f"{cpu / b[5]:9.2f} {brw:7.1f} {brw / browsers:5.2f} {harn:5.1f} {floor:7.1f} {peak:7.0f} "
            f"{missed:6d} {l0:5.1f}-{l1:5.1f}  {words}",
            flush=True,
        )


def live_sessions(url: str) -> str:
    """The server's live-session count (``hipapp.sessions.SESSIONS_PATH``), or "?" when unreadable."""
    import json

    from hipapp.sessions import SESSIONS_PATH

    try:
        with urllib.request.urlopen(url.rstrip("/") + SESSIONS_PATH, timeout=30) as r:
            return str(json.loads(r.read())["live"])
    except (OSError, ValueError, KeyError):
        return "?"


def objects_left(url: str) -> str:
    """The server's count of live App / AppState / Document / FEResult objects (``?objects``), or "?"."""
    import json

    from hipapp.sessions import SESSIONS_PATH

    try:
        with urllib.request.urlopen(url.rstrip("/") + SESSIONS_PATH + "?objects=1", timeout=60) as r:
            objs = json.loads(r.read())["objects"]
    except (OSError, ValueError, KeyError):
        return "?"
    return " ".join(f"{k} {v}" for k, v in objs.items())


def plain_gets(url: str, n: int, threads: int = 8) -> list[float]:
    """``n`` plain GETs of ``url`` (``threads`` at a time); each one's duration (s)."""

    def one(_: int) -> float:
        t0 = time.perf_counter()
        with urllib.request.urlopen(url, timeout=120) as r:
            r.read()
        return time.perf_counter() - t0

    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(one, range(n)))


def browser_sessions(
    url: str, n: int, timeout_s: float = 120.0, stop: threading.Event | None = None
) -> tuple[list[float], dict[str, float]]:
    """Open ``n`` pages at once; for each, seconds from navigation until the demo's FRIs are on screen.

    Also returns the CPU seconds the browsers (chromium's processes) and the harness (this process and
    Playwright's driver) spent from the first navigation until the last page showed its demo (or the timeout).
    """
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM,
            headless=True,
            args=["--no-sandbox", "--disable-background-networking", "--disable-gpu"],
        )
        pages = [b.new_context(viewport={"width": 1200, "height": 900}).new_page() for _ in range(n)]
        meter = CpuMeter()
        t0 = {}
        for i, pg in enumerate(pages):
            t0[i] = time.perf_counter()
            pg.goto(url, wait_until="commit")
        done: dict[int, float] = {}
        deadline = time.perf_counter() + timeout_s
        while len(done) < n and time.perf_counter() < deadline and not (stop and stop.is_set()):
            for i, pg in enumerate(pages):
                if i not in done and pg.locator(".hipapp-step-report >> text=✓").count():
                    done[i] = time.perf_counter() - t0[i]
            time.sleep(0.1)
        cpu = meter.stop()  # before the pages close: a closed page's renderer takes its CPU time with it
        for pg in pages:
            pg.context.close()
        b.close()
    return [done.get(i, float("inf")) for i in range(n)], cpu


def sigterm_while_busy(spec: str, n: int, after_s: float, baseline: Path | None) -> str:
    """Seconds from SIGTERM to the exit of a server ``after_s`` s into ``n`` sessions opening at once."""
    args, _, tree_dir = mode_of(spec, baseline)
    server = start_server(spec + "-term", args, tree_dir)
    stop = threading.Event()
    th = threading.Thread(target=lambda: browser_sessions(server.url, n, stop=stop), daemon=True)
    try:
        time.sleep(2.0)
        th.start()
        time.sleep(after_s)
        t0 = time.perf_counter()
        server.proc.send_signal(signal.SIGTERM)
        try:
            server.proc.wait(timeout=30)
            out = f"{time.perf_counter() - t0:.2f} (exit {server.proc.returncode})"
        except subprocess.TimeoutExpired:
            out = "> 30 (killed)"
    finally:
        stop.set()
        th.join(timeout=120)
        server.stop()
    return out


def cpu_words(server_cpu: float, cpu: dict[str, float], n: int, t_max: float) -> list[tuple[str, str, str]]:
    """Rows saying where the CPU of ``n`` concurrent sessions went, and the shortest time it allows.

    All of it ran on ``os.cpu_count()`` CPUs, so the last session cannot have been shown sooner than the
    total CPU divided by the CPUs (whatever the server does); ``t_max`` is the slowest session measured.
    """
    ncpu = os.cpu_count() or 1
    total = server_cpu + cpu["browser"] + cpu["harness"]
    floor = total / ncpu
    return [
        ("server CPU, total / per session (s)", f"{server_cpu:.1f} / {server_cpu / n:.2f}", "-"),
        ("browsers' CPU, total / per session (s)", f"{cpu['browser']:.1f} / {cpu['browser'] / n:.2f}", "-"),
        ("harness CPU (this script, Playwright) (s)", f"{cpu['harness']:.1f}", "-"),
        (
            f"all that CPU / {ncpu} CPUs: earliest last demo (s)",
            f"{floor:.1f}",
            f"<= 10 s possible? {'yes' if floor <= 10 else 'no'} (measured max {t_max:.1f} s)",
        ),
        (f"browsers alone / {ncpu} CPUs (s)", f"{cpu['browser'] / ncpu:.1f}", "<= 10 s to leave the server any room"),
    ]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gets", type=int, default=200)
    ap.add_argument("--browsers", type=int, default=20)
    ap.add_argument("--settle", type=float, default=60.0, help="seconds to wait before reading settled memory")
    ap.add_argument(
        "--modes",
        default="unshared,shared,threads4",
        help=f"ways of serving to compare first, comma-separated, from {', '.join(MODES)}, each also as "
        "base-NAME (served from --baseline-tree) ('' for none)",
    )
    ap.add_argument("--rounds", type=int, default=1, help="run the compared modes in turn this many times")
    ap.add_argument(
        "--baseline-tree",
        type=Path,
        default=None,
        metavar="DIR",
        help="another checkout (e.g. main's) that the base-NAME modes are served from",
    )
    ap.add_argument(
        "--memory-mode",
        default="shared",
        help="the way of serving whose memory and SIGTERM are measured (a mode name, or base-NAME)",
    )
    ap.add_argument(
        "--term-after",
        type=float,
        default=15.0,
        help="also SIGTERM a server this many s into --browsers sessions opening at once (0: not measured)",
    )
    args = ap.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    unknown = [m for m in modes + [args.memory_mode] if m.removeprefix("base-") not in MODES]
    if unknown:
        ap.error(f"unknown mode(s) {', '.join(unknown)}; choose from {', '.join(MODES)} (or base-NAME)")
    if any(m.startswith("base-") for m in modes + [args.memory_mode]) and args.baseline_tree is None:
        ap.error("base-NAME modes need --baseline-tree DIR")
    compared = compare_modes(modes, args.browsers, args.rounds, args.baseline_tree) if modes and args.browsers else []
    if compared:  # printed at once: the memory run below takes minutes more
        print_modes(compared, args.browsers)
    mem_args, mem_words, mem_tree = mode_of(args.memory_mode, args.baseline_tree)
    server = start_server(args.memory_mode, mem_args, mem_tree)
    pid = server.proc.pid
    rows = []
    try:
        time.sleep(2.0)
        start = rss_mb(pid)
        s = Sampler(pid)
        gets = plain_gets(server.url, args.gets) or [float("nan")]
        time.sleep(args.settle)
        peak_get, settled_get = s.stop(), rss_mb(pid)
        live_get = live_sessions(server.url)
        rows += [
            ("memory at start (MB)", f"{start:.0f}", "-"),
            (f"memory peak, {args.gets} plain GETs (MB)", f"{peak_get:.0f}", "-"),
            (
                f"memory {args.settle:.0f} s after the GETs (MB)",
                f"{settled_get:.0f}",
                f"<= {start + 150:.0f} (start + 150)",
            ),
            ("live sessions then", live_get, "0"),
            ("plain GET, median / max (s)", f"{statistics.median(gets):.2f} / {max(gets):.2f}", "-"),
        ]
        s = Sampler(pid)
        c0 = cpu_s(tree(pid))
        t_demo, other = (
            browser_sessions(server.url, args.browsers)
            if args.browsers
            else ([float("nan")], {"browser": 0.0, "harness": 0.0})
        )
        server_cpu = cpu_s(tree(pid)) - c0
        time.sleep(args.settle if args.browsers else 0.0)
        peak_b, settled_b = s.stop(), rss_mb(pid)
        live_b = live_sessions(server.url)
        rows += [
            (
                f"{args.browsers} sessions: demo shown, median / max (s)",
                f"{statistics.median(t_demo):.1f} / {max(t_demo):.1f}",
                "max <= 10 s",
            )
        ]
        if args.browsers:
            rows += cpu_words(server_cpu, other, args.browsers, max(t_demo))
        rows += [
            (f"memory peak, {args.browsers} sessions (MB)", f"{peak_b:.0f}", "-"),
            (
                f"memory {args.settle:.0f} s after they closed (MB)",
                f"{settled_b:.0f}",
                f"<= {start + 150:.0f} (start + 150)",
            ),
            ("live sessions then", live_b, "0"),
            ("objects left then", objects_left(server.url), "no App, AppState"),
        ]
        t0 = time.perf_counter()
        server.proc.send_signal(signal.SIGTERM)
        try:
            server.proc.wait(timeout=30)
            t_term = f"{time.perf_counter() - t0:.2f} (exit {server.proc.returncode})"
        except subprocess.TimeoutExpired:
            t_term = "> 30 (killed)"
        rows.append(("SIGTERM -> exit (s)", t_term, "<= 5 s"))
    finally:
        server.stop()
    if args.term_after > 0 and args.browsers:
        busy = sigterm_while_busy(args.memory_mode, args.browsers, args.term_after, args.baseline_tree)
        rows.append((f"SIGTERM {args.term_after:.0f} s into {args.browsers} sessions -> exit (s)", busy, "<= 5 s"))
    print(f"load average (1, 5, 15 min): {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {os.cpu_count()} CPUs")
    print(f"memory and SIGTERM, served as '{args.memory_mode}' ({mem_words}):")
    print(f"{'measurement':46s} {'value':>14s}  goal")
    for name, value, goal in rows:
        print(f"{name:46s} {value:>14s}  {goal}")


if __name__ == "__main__":
    main()
