"""
Start, watch and stop the demo's node processes (one log file per process).

=====================  ===========================================================
Function               Meaning
=====================  ===========================================================
``start_process``      start an executable, its output in ``log_dir/<name>.log``
``stop_processes``     SIGINT every live process, wait, then kill what is left
``first_failure``      the first process that exited, with the tail of its log
``log_tail``           the last lines of a log file
=====================  ===========================================================
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import time
from typing import Dict, List, Optional

STOP_TIMEOUT = 10.0


def start_process(executable: Path, arguments: List[str], log_dir: Path, verbose: bool):
    """Start ``executable`` with ``arguments``, its output in ``log_dir`` (or the terminal)."""
    name = executable.name
    if verbose:
        out = None
    else:
        out = open(log_dir / f'{name}.log', 'w')
    process = subprocess.Popen([str(executable)] + arguments, stdout=out,
                               stderr=subprocess.STDOUT if out else None,
                               env=dict(os.environ))
    if out is not None:
        out.close()
    return process


def stop_processes(processes: Dict[str, subprocess.Popen]) -> Dict[str, Optional[int]]:
    """SIGINT every live process, wait up to ``STOP_TIMEOUT``, kill the rest; return exit codes."""
    for process in processes.values():
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_TIMEOUT
    codes = {}
    for name, process in processes.items():
        try:
            codes[name] = process.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            process.kill()
            codes[name] = process.wait()
    return codes


def log_tail(path: Path, lines: int = 15) -> str:
    """Return the last ``lines`` lines of a log file (empty if it cannot be read)."""
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''


def first_failure(processes: Dict[str, subprocess.Popen], log_dir: Path) -> Optional[str]:
    """Return which process has exited, with the tail of its log, or None while all run."""
    for name, process in processes.items():
        if process.poll() is not None:
            return (f'{name} exited with code {process.returncode}:\n'
                    + log_tail(log_dir / f'{name}.log'))
    return None
