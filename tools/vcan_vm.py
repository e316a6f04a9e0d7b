#!/usr/bin/env python3
"""Run a command against a real kernel ``vcan0``: on the host when it can have one, else in a VM.

Why: the CAN-level integration tests need the kernel's SocketCAN (kernel timestamps, candump,
real sockets), and many CI machines and containers run a kernel without CAN support. Debian's
kernel package ships ``vcan.ko``, so virtme-ng can boot it under qemu with the host's file system
shared (read-only) and run the same command there.

Modes, chosen in this order (``--mode`` forces one):
  host  ``vcan0`` exists already, or ``ip link add dev vcan0 type vcan`` works here (root, a
        kernel with vcan). The command runs directly.
  vm    virtme-ng (``vng``), qemu and a kernel image under /boot are present. The guest loads
        ``vcan``, creates ``vcan0`` and runs the command in the repository root with the host's
        PATH and Python. No KVM by default (on this kind of machine a KVM guest hangs at boot);
        ``TOAST_VCAN_KVM=1`` tries it.

Outputs: the guest sees the host file system read-only. ``--out DIR`` is shared read-write (9p)
and the command finds its path in ``$TOAST_VCAN_OUT`` (also set in host mode). Standard output and
the exit status of the command come back either way.

Usage:
  python3 tools/vcan_vm.py [--out DIR] [--mode auto|host|vm] [--timeout S] -- COMMAND [ARGS...]
  python3 tools/vcan_vm.py --check      # print which mode would be used (or why none), exit 0/1

The module is also imported by tests (``tests/test_vcan_*.py``): ``probe()`` and ``run()``.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import glob
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CHANNEL = "vcan0"
GUEST_MEMORY = "2G"
GUEST_CPUS = "2"


@dataclasses.dataclass(frozen=True)
class Probe:
    """Which way a vcan0 can be had here; ``mode`` is None with ``reason`` when neither works."""

    mode: str | None  # "host", "vm" or None
    reason: str
    kernel: str | None = None


def _host_has_vcan0() -> bool:
    return Path(f"/sys/class/net/{CHANNEL}").exists()


def _try_create_host_vcan0() -> str | None:
    """Create and bring up vcan0 on the host; None on success, else the reason it failed."""
    ip = shutil.which("ip")
    if ip is None:
        return "no `ip` command (iproute2)"
    if shutil.which("modprobe"):
        subprocess.run(["modprobe", "vcan"], capture_output=True)
    add = subprocess.run([ip, "link", "add", "dev", CHANNEL, "type", "vcan"],
                         capture_output=True, text=True)
    if add.returncode != 0 and not _host_has_vcan0():
        return f"`ip link add dev {CHANNEL} type vcan` failed: {add.stderr.strip() or add.returncode}"
    up = subprocess.run([ip, "link", "set", "up", CHANNEL], capture_output=True, text=True)
    if up.returncode != 0:
        return f"`ip link set up {CHANNEL}` failed: {up.stderr.strip()}"
    return None


def _kernel_version_key(path: str) -> list[int]:
    return [int(n) for n in re.findall(r"\d+", Path(path).name)]


def find_kernel() -> str | None:
    """The kernel image for the guest: $TOAST_VCAN_KERNEL, else the newest /boot/vmlinuz-*."""
    env = os.environ.get("TOAST_VCAN_KERNEL")
    if env:
        return env if Path(env).is_file() else None
    images = [p for p in glob.glob("/boot/vmlinuz-*") if os.access(p, os.R_OK)]
    return max(images, key=_kernel_version_key) if images else None


def _vm_missing() -> list[str]:
    missing = []
    if shutil.which("vng") is None:
        missing.append("vng (pip install virtme-ng)")
    if shutil.which("qemu-system-x86_64") is None:
        missing.append("qemu-system-x86_64 (apt qemu-system-x86)")
    if shutil.which("busybox") is None and not Path("/bin/busybox").exists():
        missing.append("busybox (apt busybox-static)")
    if find_kernel() is None:
        missing.append("a kernel image /boot/vmlinuz-* (apt linux-image-amd64)")
    return missing


def probe(mode: str = "auto", create_host: bool = True) -> Probe:
    """Decide how to get a vcan0. ``create_host`` allows trying `ip link add` on the host."""
    host_reason = ""
    if mode in ("auto", "host"):
        if _host_has_vcan0():
            return Probe("host", f"host has {CHANNEL}")
        if create_host:
            failure = _try_create_host_vcan0()
            if failure is None:
                return Probe("host", f"created {CHANNEL} on the host")
            host_reason = failure
        else:
            host_reason = f"host has no {CHANNEL}"
        if mode == "host":
            return Probe(None, host_reason)
    missing = _vm_missing()
    if missing:
        why = "VM runner unavailable, missing: " + ", ".join(missing)
        return Probe(None, f"{host_reason}; {why}" if host_reason else why)
    return Probe("vm", "virtme-ng VM with the host's kernel package", kernel=find_kernel())


def _guest_script(command: list[str], guest_out: str) -> str:
    """The shell line the guest runs: vcan0 up, the host's environment, the command."""
    env_keep = {k: os.environ[k] for k in ("PATH", "PYTHONPATH", "HOME", "LANG", "CI")
                if k in os.environ}
    env_keep["TOAST_VCAN_OUT"] = guest_out
    env_keep["TOAST_VCAN_MODE"] = "vm"
    env_keep["PYTHONDONTWRITEBYTECODE"] = "1"  # the guest's view of the repository is read-only
    exports = " ".join(f"{k}={shlex.quote(v)}" for k, v in env_keep.items())
    return (
        f"modprobe vcan && ip link add dev {CHANNEL} type vcan && ip link set up {CHANNEL} && "
        f"cd {shlex.quote(str(REPO))} && export {exports} && exec {shlex.join(command)}"
    )


def vm_argv(command: list[str], out_dir: Path, kernel: str) -> list[str]:
    """The `vng` command line (exposed for tests and for --dry-run)."""
    argv = ["vng", "--run", kernel, "--force-9p", "--memory", GUEST_MEMORY, "--cpus", GUEST_CPUS,
            "--cwd", str(REPO), "--rwdir", str(out_dir),
            "--exec", _guest_script(command, str(out_dir))]
    if os.environ.get("TOAST_VCAN_KVM") != "1":
        argv.insert(3, "--disable-kvm")
    return argv


@dataclasses.dataclass
class Result:
    mode: str
    returncode: int
    stdout: str
    seconds: float


def run(command: list[str], out_dir: Path, mode: str = "auto", timeout: float = 900.0,
        stream: bool = False) -> Result:
    """Run ``command`` where a vcan0 exists; raise RuntimeError naming why when none can be had."""
    if not command:
        raise ValueError("vcan_vm.run: empty command")
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    found = probe(mode)
    if found.mode is None:
        raise RuntimeError(f"no vcan0: {found.reason}")
    if found.mode == "host":
        env = dict(os.environ, TOAST_VCAN_OUT=str(out_dir), TOAST_VCAN_MODE="host")
        argv, cwd = command, REPO
    else:
        env = dict(os.environ)
        argv, cwd = vm_argv(command, out_dir, found.kernel or ""), REPO
    start = time.monotonic()
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            errors="replace", start_new_session=True)
    timed_out = threading.Event()

    def _kill() -> None:  # a watchdog: a hung guest prints nothing, so a read loop cannot time out
        timed_out.set()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)

    watchdog = threading.Timer(timeout, _kill)
    watchdog.start()
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if stream:
                sys.stdout.write(line)
                sys.stdout.flush()
        proc.wait()
    finally:
        watchdog.cancel()
    if timed_out.is_set():
        lines.append(f"\nvcan_vm: timed out after {timeout:.0f} s, killed\n")
        return Result(found.mode, 124, "".join(lines), time.monotonic() - start)
    return Result(found.mode, proc.returncode, "".join(lines), time.monotonic() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=REPO / "build" / "vcan",
                        help="writable output folder, $TOAST_VCAN_OUT for the command")
    parser.add_argument("--mode", choices=("auto", "host", "vm"), default="auto")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds, then killed")
    parser.add_argument("--check", action="store_true", help="only say which mode would be used")
    parser.add_argument("command", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    if args.check:
        found = probe(args.mode)
        print(f"vcan_vm: mode={found.mode} ({found.reason})")
        return 0 if found.mode else 1
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given (put it after --)")
    try:
        result = run(command, args.out, args.mode, args.timeout, stream=True)
    except RuntimeError as exc:
        print(f"vcan_vm: {exc}", file=sys.stderr)
        return 3
    print(f"vcan_vm: mode={result.mode} exit={result.returncode} in {result.seconds:.1f} s",
          file=sys.stderr)
    return result.returncode


if __name__ == "__main__":
    sys.exit(main())
