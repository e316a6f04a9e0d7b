"""One CAN-level session on a kernel vcan0, run by tests/test_vcan_nodes.py (on the host when it has
vcan, else inside the virtme-ng VM through tools/vcan_vm.py). Not a test module itself.

  python3 tests/vcan_session.py OUT      # OUT holds scenario.toml and Pendulum.fmu

Starts `candump -L vcan0`, the controller node (the native TOAST controller, `--native`: the C
library, its MPC on a worker thread; the model's record file cached on the host beforehand, so
the node imports no torch) and the plant node as separate processes, lets them run together for RUN_S seconds once both are up, stops the plant node
(SIGTERM), lets the controller run on without its sensor frames for GAP_S, stops it (SIGTERM) and
candump (SIGINT). Writes OUT/session.json with wall-clock (CLOCK_REALTIME, the clock of candump's
kernel timestamps) marks and every exit status; the nodes write OUT/plant and OUT/controller.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

RUN_S = 3.0
GAP_S = 1.0
START_TIMEOUT_S = 400.0  # imports in the emulated VM take tens of seconds


def _node(role: str, out: Path, extra: list[str]) -> tuple[subprocess.Popen, Path]:
    log = out / f"{role}.out"
    cmd = [sys.executable, "-m", "scenarios.cli", "node", role, "--scenario", str(out / "scenario.toml"),
           "--interface", "socketcan", "--channel", "vcan0", "--out", str(out / role), "--duration", "0", *extra]
    return subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT), log


def _wait_running(logs: list[Path], procs: list[subprocess.Popen]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if all("running on" in p.read_text() for p in logs if p.exists()) and all(p.exists() for p in logs):
            return
        for proc, log in zip(procs, logs):
            if proc.poll() is not None:
                raise SystemExit(f"{log.name}: node exited early ({proc.returncode}):\n{log.read_text()}")
        time.sleep(0.2)
    raise SystemExit(f"nodes not running after {START_TIMEOUT_S} s")


def main(out: Path) -> int:
    marks: dict[str, float] = {}
    candump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=open(out / "candump.log", "w"),
                               stderr=subprocess.PIPE)
    controller, c_log = _node("controller", out, ["--native"])
    plant, p_log = _node("plant", out, ["--fmu", str(out / "Pendulum.fmu")])
    codes: dict[str, int | None] = {}
    try:
        _wait_running([c_log, p_log], [controller, plant])
        marks["both_running"] = time.time()
        time.sleep(RUN_S)
        marks["plant_sigterm"] = time.time()
        plant.send_signal(signal.SIGTERM)
        codes["plant"] = plant.wait(timeout=60)
        marks["plant_exited"] = time.time()
        time.sleep(GAP_S)
        marks["controller_sigterm"] = time.time()
        controller.send_signal(signal.SIGTERM)
        codes["controller"] = controller.wait(timeout=60)
    finally:
        for proc in (plant, controller):
            if proc.poll() is None:
                proc.kill()
        candump.send_signal(signal.SIGINT)
        try:
            codes["candump"] = candump.wait(timeout=10)
        except subprocess.TimeoutExpired:
            candump.kill()
            codes["candump"] = None
        (out / "session.json").write_text(json.dumps({"marks": marks, "returncodes": codes,
                                                      "run_s": RUN_S, "gap_s": GAP_S}, indent=2) + "\n")
    print("session:", json.dumps(codes), flush=True)
    return 0 if codes.get("plant") == 0 and codes.get("controller") == 0 else 1


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]).resolve()))
