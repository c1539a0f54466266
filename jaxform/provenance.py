"""What every result file carries beside its numbers: the command that made it, the date and the machine."""

from __future__ import annotations

import os
import platform
import sys
import time
from typing import Optional, Sequence


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            return names[0]
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    import jax

    return {"cpu": cpu_name(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "jax": jax.__version__,
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()]}


def machine_line(m: dict) -> str:
    """One line for a page: `AMD EPYC, 2 cores, Linux-..., jax 0.10.2 (cpu)`."""
    return f"{m['cpu']}, {m['cores']} cores, {m['platform']}, jax {m['jax']} ({m['backend']})"


def command(argv: Optional[Sequence[str]] = None, module: Optional[str] = None) -> str:
    """The command line that is running, as a user types it: `python -m jaxform.X ...` for a module of this
    package (`python -m` leaves the module's path in argv[0]), else `python SCRIPT ...`. argv: the
    arguments a main() was given instead of sys.argv[1:]; module: that main's module, named whatever
    argv[0] is (a main called from Python)."""
    if module is None:
        pkg = os.path.dirname(os.path.abspath(__file__))
        argv0 = os.path.abspath(sys.argv[0])
        prog = ["-m", "jaxform." + os.path.splitext(os.path.relpath(argv0, pkg))[0].replace(os.sep, ".")] \
            if argv0.startswith(pkg + os.sep) else [sys.argv[0]]
    else:
        prog = ["-m", module]
    return " ".join(["python"] + prog + list(sys.argv[1:] if argv is None else argv))


def header(argv: Optional[Sequence[str]] = None, module: Optional[str] = None) -> dict:
    """{"command", "date", "machine"}: the head of every benchmarks/results/*.json (`command`'s arguments)."""
    return {"command": command(argv, module), "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": machine()}
