"""CAN-level integration on a real kernel vcan0: controller and plant nodes as separate processes.

One session (tests/vcan_session.py) runs on a kernel vcan0 -- directly where the host has one,
else inside the virtme-ng VM (tools/vcan_vm.py) -- and the tests below check what it left:
candump's capture with kernel timestamps, each node's recording and summary. The controller node
runs the real TOAST controller in C (`toast node controller --native`: SMPPI, Jacobians and
Riccati on a worker thread, the feedback every 10 ms; no torch in the node, which the emulated VM
could not import in minutes). What that covers: docs/integration.md.

Tolerances (justified in docs/integration.md, "Cycle times"): the nodes sleep to absolute
deadlines ``start + k h``, so the schedule cannot drift; what a loaded or emulated machine adds is
overruns, which a node absorbs by skipping periods and reports. So the kernel's mean interval must
equal the sender's own effective period, a sender that kept up must show the DBC cycle (median
within 10 %), and every stall as long as a timeout must have been reported as one.
"""
from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tools import vcan_vm

from scenarios.can import database as can_database, e2e  # noqa: E402
from scenarios.can.database import MODE_NORMAL, MODE_SAFE  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PROBE = vcan_vm.probe()
pytestmark = [pytest.mark.vcan, pytest.mark.skipif(PROBE.mode is None, reason=f"no vcan0: {PROBE.reason}")]

# K of the session's SMPPI: the emulated guest runs the C rollouts about 50x slower than the host
# (a K = 1000 plan took 0.7-1.0 s there) and its two vCPUs are mostly taken by the two node loops,
# so the worker thread gets little of them; with 200 samples a plan took 0.8 s there
VM_SAMPLES = 200
STATE_ID, CMD_ID = 0x100, 0x080  # PendulumState, PendulumCmd (scenarios/dbc/toast.dbc)
LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-Fa-f]+)#([0-9A-Fa-f]*)$")


def _scenario(out: Path, model: Path) -> Path:
    path = out / "scenario.toml"
    path.write_text(textwrap.dedent(f"""
        # CAN-level session of tests/test_vcan_nodes.py: pendulum swing-up, no wind.
        name = "vcan_nodes"
        task = "swing_up"
        duration = 4.0
        seed = 3
        [plant]
        model = "pendulum"
        [initial]
        theta = 3.14159
        [controller]
        kind = "toast"
        model = "{model}"
        [controller.parameters.smppi]
        num_samples = {VM_SAMPLES}
        [wind]
        profile = "none"
    """))
    return path


@pytest.fixture(scope="module")
def session():
    import plant_models
    from toast_controller.native import ensure_library, model_weights

    # build/ rather than pytest's tmp folders: a long session must not be cleaned away by another
    # pytest run's tmp rotation, and it is kept for inspection after a failure
    out = REPO / "build" / "vcan_session"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    # built here and copied: the VM sees the repository read-only, and a rebuild on the host
    # during the session must not swap the plant's FMU
    shutil.copy2(plant_models.ensure_fmu("Pendulum"), out / "Pendulum.fmu")
    model = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
    _scenario(out, model)
    # the C library and the model's record file, built here: the guest sees build/ read-only, and
    # writing the record file there would need torch
    ensure_library()
    model_weights(model, out)
    result = vcan_vm.run([sys.executable, "tests/vcan_session.py", str(out)], out, timeout=1200)
    print(f"vcan session: mode {result.mode}, {result.seconds:.0f} s, exit {result.returncode}")
    (out / "runner.log").write_text(result.stdout)
    assert result.returncode == 0, result.stdout[-6000:]
    frames: dict[int, list[tuple[float, bytes]]] = {}
    for line in (out / "candump.log").read_text().splitlines():
        m = LINE.match(line.strip())
        assert m, f"candump -L line not understood: {line!r}"
        frames.setdefault(int(m[3], 16), []).append((float(m[1]), bytes.fromhex(m[4])))
    return {"out": out, "result": result, "frames": frames,
            "marks": json.loads((out / "session.json").read_text())["marks"],
            "plant": json.loads((out / "plant" / "summary.json").read_text()),
            "controller": json.loads((out / "controller" / "summary.json").read_text())}


def test_the_controller_node_ran_the_native_toast_controller(session):
    """Its commands came from the C library's TOAST controller: every normal-mode step recorded the
    plan it tracked (its MPC instant t_mpc) and the Riccati gain K. How many plans the worker
    thread finished depends on the CPU the emulated guest gets (printed; the worker itself is
    tested on the host, tests/test_native_realtime.py and the udp_multicast node test)."""
    from mcap.reader import make_reader

    mpc = session["controller"]["mpc"]
    print("controller plans:", json.dumps(mpc))
    assert mpc["plans"] >= 1, mpc
    with open(session["out"] / "controller" / "run.mcap", "rb") as f:
        internals = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/controller/internals"])]
    normal = [i for i in internals if i.get("mode") == MODE_NORMAL]
    planned = [i for i in normal if i["t_mpc"] is not None]
    assert planned, "no normal-mode step tracked a plan"
    # before the first plan committed (its latency) the node sent the nominal first action
    waiting = normal[:normal.index(planned[0])]
    assert all(i["t_mpc"] is None and i["u"] == [0.0] for i in waiting)
    assert all(len(i["K"]) == 2 and any(k != 0.0 for k in i["K"]) and math.isfinite(i["t_mpc"]) for i in planned)
    assert all(i["t_mpc"] is not None for i in normal[len(waiting):])  # a plan, once there, stays
    assert len({i["t_mpc"] for i in planned}) <= mpc["plans"]  # no plan but the committed ones was tracked


def _window(session, frame_id: int) -> np.ndarray:
    """Kernel timestamps of a frame id while both nodes ran (after a settling second)."""
    m = session["marks"]
    ts = np.array([t for t, _ in session["frames"].get(frame_id, [])])
    return ts[(ts > m["both_running"] + 1.0) & (ts < m["plant_sigterm"])]


def test_both_nodes_exchange_frames_on_vcan0(session):
    plant, ctrl = session["plant"], session["controller"]
    assert plant["interface"] == "socketcan" and plant["channel"] == "vcan0"
    assert len(_window(session, STATE_ID)) > 20 and len(_window(session, CMD_ID)) > 20
    # the nodes' own counts, as many as the guest's wall-clock loops reached: the guest is emulated
    # and, with the test suite on parallel workers, shares the host's cores with the other worker
    # (42 of the 3 s's 300 periods seen on a loaded host); missed periods are counted, not hidden
    assert plant["frames_sent"] > 20 and plant["frames_received"] > 20
    # every sensor frame on the bus once the controller was up (its first command frame; the plant
    # may start first) reached the controller, and every command frame while the plant ran the plant
    first_cmd = min(t for t, _ in session["frames"][CMD_ID])
    sensor_after = sum(1 for t, _ in session["frames"][STATE_ID] if t >= first_cmd)
    assert sensor_after - 1 <= ctrl["frames_received"] <= plant["frames_sent"], (sensor_after, ctrl["frames_received"])
    assert plant["error"] is None and ctrl["error"] is None


def test_candump_capture_decodes_with_cantools(session):
    db = can_database.DEFAULT_DBC
    log = (session["out"] / "candump.log").read_text()
    proc = subprocess.run([sys.executable, "-m", "cantools", "decode", str(db)], input=log, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("PendulumState(") == len(session["frames"][STATE_ID])
    assert proc.stdout.count("PendulumCmd(") == len(session["frames"][CMD_ID])
    assert re.search(r"theta: -?\d", proc.stdout) and re.search(r"Mode: (normal|hold|safe)", proc.stdout)


def _effective_period(summary: dict) -> float:
    """The sender's own account of its mean interval: periods elapsed / frames sent per id."""
    return summary["step_s"] * summary["steps"] / summary["cycles"]


def test_cycle_times_from_kernel_timestamps(session):
    """Kernel timestamps against the DBC cycle and against the sender's own accounting.

    Always: over the sender's whole life the kernel's mean interval equals the sender's effective
    period (periods elapsed / frames sent) within 10 % -- its schedule is true to the wall clock,
    it neither bursts nor loses frames, and every overrun it had is one it reported. A sender that
    kept up (overran in under 10 % of its steps: an overrun touches at most the two intervals
    around it, and a node that rarely overruns is rarely late within a period either) must also
    show the DBC cycle itself: median interval within 10 % of GenMsgCycleTime. On an emulated VM under load a node can lack the CPU
    for 10 ms; it then says so (overruns, skipped_periods, busy_ms_per_cycle in its summary)."""
    db = can_database.load()
    report = {}
    kept_up = 0
    for frame_id, node in ((STATE_ID, "plant"), (CMD_ID, "controller")):
        summary = session[node]
        ts = np.array([t for t, _ in session["frames"][frame_id]])
        gaps = np.diff(ts)
        cycle = db.by_id[frame_id].cycle_s
        effective = _effective_period(summary)
        report[db.by_id[frame_id].name] = {
            "median_ms": round(float(np.median(gaps)) * 1e3, 3), "mean_ms": round(float(gaps.mean()) * 1e3, 3),
            "max_ms": round(float(gaps.max()) * 1e3, 3), "effective_ms": round(effective * 1e3, 3),
            "overrun_share": round(summary["overruns"] / summary["cycles"], 3),
            "busy_ms_per_cycle": summary["busy_ms_per_cycle"]}
        assert len(ts) == summary["frames_sent"], (node, len(ts), summary["frames_sent"])
        assert abs(gaps.mean() - effective) <= 0.1 * effective, report
        if summary["overruns"] < 0.1 * summary["cycles"]:
            kept_up += 1
            assert abs(np.median(gaps) - cycle) <= 0.1 * cycle, report
    print("cycle times:", json.dumps(report), f"({kept_up} of 2 senders kept the 10 ms cycle)")


def test_the_controller_keeps_its_cycle_where_the_plant_keeps_its_own(session):
    """Issue #14's criterion: the TOAST controller node, MPC included, is no slower than the plant
    node. Where the plant node kept the DBC cycle (overruns in under 10 % of its steps), the
    controller node must have too. (Where the emulated guest cannot run even the plant node at
    10 ms, this says nothing; the test above still checks each sender's accounting.)"""
    share = {node: session[node]["overruns"] / session[node]["cycles"] for node in ("plant", "controller")}
    print("overrun share:", json.dumps({k: round(v, 3) for k, v in share.items()}))
    if share["plant"] < 0.1:
        assert share["controller"] < 0.1, share


def test_every_stall_the_length_of_a_timeout_was_reported(session):
    """Supervision checked against the kernel's view: each gap of the sensor frame of at least the
    timeout (10 cycles) while both ran shows up as a controller timeout event."""
    db = can_database.load()
    limit = 10 * db.by_id[STATE_ID].cycle_s
    gaps = np.diff(_window(session, STATE_ID))
    long_gaps = int((gaps >= limit + 0.02).sum())  # 20 ms margin: the two sides' clocks sample differently
    timeouts = session["controller"]["events"].get("timeout", 0)
    assert timeouts >= long_gaps + 1, (long_gaps, session["controller"]["events"])  # +1: the plant stop


def test_counters_and_crc_are_clean(session):
    db = can_database.load()
    for frame_id, frames in session["frames"].items():
        spec = db.by_id[frame_id]
        counters = []
        for t, payload in frames:
            assert e2e.crc_ok(payload, spec.data_id), f"{spec.name}: CRC error at {t}"
            counters.append(e2e.counter_of(payload))
        deltas = [(b - a) % 16 for a, b in zip(counters, counters[1:])]
        assert set(deltas) == {1}, f"{spec.name}: counter deltas {sorted(set(deltas))}"
    for node in ("plant", "controller"):
        s = session[node]
        assert s["crc_errors"] == 0 and s["counter_errors"] == 0 and s["unknown_frames"] == 0, s


def test_plant_stop_makes_controller_time_out_and_command_the_safe_action(session):
    """After the plant stops, the controller holds for the hold time (timeout_cycles x
    GenMsgCycleTime = 100 ms, the DBC's timeout) and then commands the safe action, from its
    first step after the hold expired.

    From the kernel timestamps: the hold timer starts when the controller took the last sensor
    frame in, which is after the kernel stamped it and no later than the controller's next command
    frame but one (it receives, then sends, in one step; a frame arriving between the two is taken
    in by the next step). So no safe frame before last_state + 100 ms, and no hold frame after the
    second command frame after it + 100 ms + one cycle (the time from the decision to the send).
    Where the controller kept its cycle meanwhile (no interval of its frames above 1.5 cycles), the
    whole reaction also fits the DBC bound 100 ms + 3 cycles (one cycle each: receive, next step,
    its lateness)."""
    db = can_database.load()
    m = session["marks"]
    cmd = db.by_id[CMD_ID]
    hold = 10 * db.by_id[STATE_ID].cycle_s
    cycle = cmd.cycle_s
    last_state = max(t for t, _ in session["frames"][STATE_ID] if t < m["plant_exited"])
    after = [(t, cmd.message.decode(p, decode_choices=False)) for t, p in session["frames"][CMD_ID]
             if t > last_state]
    safe = [(t, d) for t, d in after if d["Mode"] == MODE_SAFE]
    assert safe, "no safe-mode command after the plant stopped"
    t_safe = safe[0][0]
    assert t_safe >= last_state + hold - 0.001, f"safe {1e3 * (t_safe - last_state):.1f} ms after the last frame"
    # the frame may arrive between a step's receive and its send: then the next step takes it in
    taken_in_by = after[min(1, len(after) - 1)][0]
    late_hold = [t - last_state for t, d in after if d["Mode"] != MODE_SAFE and t > taken_in_by + hold + cycle]
    assert not late_hold, f"still holding {late_hold} s after the last sensor frame"
    assert all(d["u"] == 0.0 for _, d in safe), "the safe action is zero torque"
    assert all(d["Mode"] == MODE_SAFE for t, d in after if t >= t_safe), "left safe mode without sensor frames"
    ctrl = session["controller"]
    assert ctrl["events"].get("timeout", 0) >= 1 and ctrl["events"].get("safe_action", 0) >= 1
    # did the controller keep its cycle while this happened? (its own frames, kernel timestamps)
    around = np.array([t for t, _ in session["frames"][CMD_ID] if last_state - hold <= t <= t_safe])
    worst = float(np.diff(around).max()) if len(around) > 1 else math.inf
    print(f"safe action {1e3 * (t_safe - last_state):.1f} ms after the last sensor frame "
          f"(controller's longest interval meanwhile {1e3 * worst:.1f} ms)")
    if worst <= 1.5 * cycle:
        assert t_safe - last_state <= hold + 3 * cycle, t_safe - last_state


def test_nodes_stop_cleanly_on_sigterm_with_recordings_closed(session):
    from mcap.reader import make_reader

    for node in ("plant", "controller"):
        s = session[node]
        assert s["stopped_by"] == "SIGTERM", s
        with open(session["out"] / node / "run.mcap", "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count > 0, node
            n_frames = sum(1 for _ in reader.iter_messages(topics=["/can/frames"]))
        assert n_frames == s["frames_sent"] + s["frames_received"]
