"""The vcan runner (tools/vcan_vm.py) and the kernel-CAN tests it runs in the VM.

Protects: the runner says exactly what is missing when it cannot get a vcan0; the guest command
line boots without KVM, shares only the output folder writable and creates vcan0 before the
command; and every test marked `vcan` that needs a kernel vcan0 inside its own process (e.g.
tests/test_engine_vcan.py) passes there, so CI runs them through the VM on a host without CAN.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tools import vcan_vm

REPO = Path(__file__).resolve().parents[1]

# Host-side drivers of their own VM session: not run again inside the VM.
HOST_DRIVERS = {"test_vcan_vm.py", "test_vcan_nodes.py"}


def test_runner_names_what_is_missing(tmp_path):
    env = dict(os.environ, PATH=str(tmp_path), TOAST_VCAN_KERNEL=str(tmp_path / "no-kernel"))
    out = subprocess.run([sys.executable, str(REPO / "tools" / "vcan_vm.py"), "--check", "--mode", "vm"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 1
    for missing in ("vng", "qemu-system-x86_64", "kernel image"):
        assert missing in out.stdout, out.stdout


def test_guest_command_line(tmp_path):
    argv = vcan_vm.vm_argv(["python3", "-c", "print(1)"], tmp_path, "/boot/vmlinuz-test")
    assert argv[:3] == ["vng", "--run", "/boot/vmlinuz-test"]
    assert "--force-9p" in argv and argv[argv.index("--rwdir") + 1] == str(tmp_path)
    if os.environ.get("TOAST_VCAN_KVM") != "1":
        assert "--disable-kvm" in argv
    script = argv[argv.index("--exec") + 1]
    assert script.startswith("modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0 && ")
    assert f"TOAST_VCAN_OUT={tmp_path}" in script and script.endswith("exec python3 -c 'print(1)'")


def _kernel_vcan_test_files() -> list[str]:
    files = []
    for path in sorted((REPO / "tests").glob("test_*.py")):
        if path.name not in HOST_DRIVERS and re.search(r"pytest\.mark\.vcan\b", path.read_text()):
            files.append(f"tests/{path.name}")
    return files


PROBE = vcan_vm.probe()


@pytest.mark.vcan
@pytest.mark.skipif(PROBE.mode != "vm", reason="runs the kernel vcan tests in the VM; "
                    + ("this host has vcan0, they run directly" if PROBE.mode == "host" else PROBE.reason))
def test_kernel_vcan_tests_pass_inside_the_vm(tmp_path):
    files = _kernel_vcan_test_files()
    assert files, "no test marked vcan besides the host drivers"
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "vcan", "-p", "no:cacheprovider", "-rs", *files]
    result = vcan_vm.run(cmd, tmp_path, mode="vm", timeout=1200)
    print(f"in-VM pytest {' '.join(files)}: {result.seconds:.0f} s")
    tail = result.stdout[-4000:]
    assert result.returncode == 0, tail
    assert re.search(r"\d+ passed", tail) and "skipped" not in tail.split("passed")[-1], tail
