#!/usr/bin/env python
"""Start N processes of one command on this machine as one `jax.distributed` job (docs/MULTIHOST.md).

    python scripts/launch_local.py -n 2 [--cpu-devices K] -- python scripts/train.py --env ... --devices all

Process i runs COMMAND plus `--distributed --coordinator-address 127.0.0.1:<free port> --num-processes N
--process-id i`. Their output is streamed with a `[i] ` prefix (stdout to stdout, stderr to stderr). When one
process fails, the others are stopped (SIGTERM, then SIGKILL after --grace-s) and the launcher exits with the
first failure's status (128 + signal for a process killed by a signal); 0 when every process succeeds. A
SIGTERM to the launcher is passed on to every process (a multi-process training run stops after its chunk,
with a checkpoint, as on a preemption) and the launcher waits for them; Ctrl-C reaches them from the
terminal itself (the first stops the run after its chunk). `--cpu-devices K` gives each process K CPU devices
(XLA's --xla_force_host_platform_device_count, added to XLA_FLAGS; JAX_PLATFORMS=cpu): how the tests run
several devices per process on one CPU.

Before starting anything it checks what would otherwise fail inside every process: a COMMAND that cannot be
run (not found, not executable), a --port another process listens on, and XLA_FLAGS that XLA refuses
(`tqc_platform.preflight`). Each is one line on stderr and exit status 2, like a bad option.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import List, Optional, Sequence


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_command(command: Sequence[str], n: int, i: int, port: int) -> List[str]:
    return list(command) + ["--distributed", "--coordinator-address", f"127.0.0.1:{port}", "--num-processes", str(n),
                            "--process-id", str(i)]


def process_env(cpu_devices: Optional[int]) -> dict:
    env = dict(os.environ)
    if cpu_devices is not None:
        env["JAX_PLATFORMS"] = "cpu"
        if "XLA_FLAGS" not in env:
            from tqc_platform import configure_cpu_xla_flags

            configure_cpu_xla_flags(env)  # what importing tqc_jax would set, kept next to the device count
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={cpu_devices}".strip()
    return env


def command_problem(command: Sequence[str]) -> Optional[str]:
    """Why COMMAND cannot be started (its program not found on PATH, or not executable), or None."""
    program = command[0]
    if os.sep in program or (os.altsep and os.altsep in program):
        if not os.path.exists(program):
            return f"{program}: no such file"
        if os.path.isdir(program) or not os.access(program, os.X_OK):
            return f"{program}: not an executable file"
        return None
    if shutil.which(program) is None:
        return f"{program}: command not found (not on PATH)"
    return None


def preflight(command: Sequence[str], port: Optional[int], env: dict) -> Optional[str]:
    """The first reason the processes could not start (one line), or None."""
    from tqc_platform.preflight import port_problem, xla_flags_problem

    problem = command_problem(command)
    if problem:
        return f"launch_local.py: cannot run the command: {problem}"
    if port is not None:
        problem = port_problem(port)
        if problem:
            return f"--port {port}: {problem}; choose another --port or leave it out (a free one is chosen)"
    return xla_flags_problem(env)  # marks the flags checked in env: the processes do not probe them again


def exit_status(returncode: int) -> int:
    return 128 - returncode if returncode < 0 else returncode


class Launcher:
    def __init__(self, command: Sequence[str], n: int, cpu_devices: Optional[int], grace_s: float,
                 port: Optional[int] = None, env: Optional[dict] = None):
        self.port = port or free_port()
        self.grace_s = grace_s
        self.lock = threading.Lock()
        env = process_env(cpu_devices) if env is None else env
        self.procs: List[subprocess.Popen] = []
        try:
            for i in range(n):
                self.procs.append(subprocess.Popen(process_command(command, n, i, self.port), env=env, text=True,
                                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=1))
        except OSError:  # the ones started already are stopped: none runs alone
            self.stop()
            raise
        self.threads = [threading.Thread(target=self.stream, args=(i, pipe, out), daemon=True)
                        for i, p in enumerate(self.procs) for pipe, out in ((p.stdout, sys.stdout), (p.stderr, sys.stderr))]
        for t in self.threads:
            t.start()

    def stream(self, i: int, pipe, out) -> None:
        for line in pipe:
            with self.lock:
                out.write(f"[{i}] {line}")
                out.flush()

    def stop(self) -> None:
        """SIGTERM to every process still running, SIGKILL to those still running after the grace period."""
        running = [p for p in self.procs if p.poll() is None]
        for p in running:
            p.terminate()
        deadline = time.monotonic() + self.grace_s
        for p in running:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def wait(self) -> int:
        """0 once every process exited with 0; else the first failure's status, the others stopped."""
        status = 0
        while True:
            codes = [p.poll() for p in self.procs]
            failed = [c for c in codes if c not in (None, 0)]
            if failed:
                status = exit_status(failed[0])
                self.stop()
                break
            if all(c == 0 for c in codes):
                break
            time.sleep(0.1)
        for t in self.threads:
            t.join(timeout=5)
        return status


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--" not in argv:
        print("error: usage: launch_local.py [-n N] [--cpu-devices K] -- COMMAND ...", file=sys.stderr)
        return 2
    split = argv.index("--")
    p = argparse.ArgumentParser(prog="launch_local.py", description=__doc__.split("\n\n")[0])
    p.add_argument("-n", "--num-processes", type=int, default=2, help="processes to start (default 2)")
    p.add_argument("--cpu-devices", type=int, default=None, help="CPU devices per process (fake ones, for tests)")
    p.add_argument("--grace-s", type=float, default=10.0, help="seconds between SIGTERM and SIGKILL when stopping")
    p.add_argument("--port", type=int, default=None, help="the coordinator's port (default: a free one)")
    args = p.parse_args(argv[:split])
    command = argv[split + 1:]
    if not command:
        print("error: launch_local.py: no command after --", file=sys.stderr)
        return 2
    if args.num_processes < 1:
        print(f"error: -n must be a positive integer, got {args.num_processes}", file=sys.stderr)
        return 2
    if args.cpu_devices is not None and args.cpu_devices < 1:
        print(f"error: --cpu-devices must be a positive integer, got {args.cpu_devices}", file=sys.stderr)
        return 2
    env = process_env(args.cpu_devices)
    problem = preflight(command, args.port, env)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        launcher = Launcher(command, args.num_processes, args.cpu_devices, args.grace_s, args.port, env)
    except OSError as e:
        print(f"error: launch_local.py: cannot run the command: {command[0]}: {e.strerror or e}", file=sys.stderr)
        return 2

    def on_term(signum, frame):
        for p in launcher.procs:
            if p.poll() is None:
                p.send_signal(signum)

    signal.signal(signal.SIGTERM, on_term)
    # Ctrl-C reaches every process of the terminal's group: the runs stop after their chunk (a second one aborts
    # them); the launcher waits for them. (A handler, not SIG_IGN, which the processes would inherit.)
    signal.signal(signal.SIGINT, lambda signum, frame: None)
    return launcher.wait()


if __name__ == "__main__":
    sys.exit(main())
