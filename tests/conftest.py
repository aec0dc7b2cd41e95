"""Shared fixtures: free loopback ports, process helpers and deadline waits."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from apps.bus import free_port  # noqa: F401  (tests import it from here)

ROOT = Path(__file__).resolve().parents[1]
UVMS = [sys.executable, "-m", "apps.cli"]


def wait_for(condition, timeout: float = 10.0, interval: float = 0.02, what: str = "condition"):
    """Poll ``condition`` until it returns a truthy value; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = condition()
        if last:
            return last
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what} (last: {last!r})")


def pids_with(*needles: str) -> list[int]:
    """Pids of live processes whose command line contains every needle."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split()[2]
        except OSError:
            continue
        if state != "Z" and all(n in cmd for n in needles):
            out.append(int(d.name))
    return out


class Procs:
    """Starts uvms processes and makes sure none outlives the test."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.started: list[subprocess.Popen] = []

    def start(self, *args: str, log: str | None = None, **kw) -> subprocess.Popen:
        out = open(self.tmp / (log or f"proc{len(self.started)}.log"), "w")
        p = subprocess.Popen([*UVMS, *args], stdout=out, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, cwd=ROOT, **kw)
        self.started.append(p)
        return p

    def run(self, *args: str, timeout: float = 30.0, **kw) -> subprocess.CompletedProcess:
        return subprocess.run([*UVMS, *args], capture_output=True, text=True, cwd=ROOT,
                              timeout=timeout, stdin=subprocess.DEVNULL, **kw)

    def stop_all(self):
        for p in self.started:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.started:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(2)


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    yield ps
    ps.stop_all()


@pytest.fixture
def port():
    return free_port()


def write_mission(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def on_this_machine(mission: Path, tmp_path: Path) -> str:
    """``mission``, or a copy of it whose ``cpus`` lists name CPUs this
    machine has (CPU n becomes the n-th one here, modulo their number) when
    it lacks one of those the file gives: a shipped mission pins CPUs 0 and
    1, which a cpuset may not offer."""
    import os
    import re
    here = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    text = mission.read_text()
    pins = re.compile(r"(cpus: *)\[([0-9, ]*)\]")
    wanted = {int(c) for m in pins.finditer(text) for c in m.group(2).split(",") if c.strip()}
    if not here or wanted <= set(here):
        return str(mission)

    def remap(m):
        cpus = [here[int(c) % len(here)] for c in m.group(2).split(",") if c.strip()]
        return f"{m.group(1)}[{', '.join(map(str, dict.fromkeys(cpus)))}]"
    copy = tmp_path / mission.name
    copy.write_text(pins.sub(remap, text))
    return str(copy)
