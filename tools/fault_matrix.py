"""The fault matrix of docs/engine.md: every fault kind on every sender, measured from recordings.

Each case runs the pendulum with the PD unit for a short time with one fault in the window
[START, END), reads the `/events` topic back from the case's run.mcap (foxglove.Log, decoded here
without a protobuf package) and reports, for the node that receives the faulty frames:
- detection: the first supervision event (crc_error, counter_*, out_of_range, deadline_miss,
  timeout) at or after the fault's start, and its delay;
- reaction: the fallback's hold and safe_action events during the fault (delay from the start);
- recovery: the supervision's `recovered` and the fallback's `normal` after the fault's end
  (delay from the end), and what the receiver needed (the `recovered` event's detail).

A second table puts two faults on one sender at once (OVERLAPPING: a delay running into a
silence, a drop inside a counter freeze, two freezes back to back and with a one-frame gap),
measured the same way over the union of their windows.

    python3 -m tools.fault_matrix              # the markdown tables of docs/engine.md
    python3 -m tools.fault_matrix --json m.json
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

SCENARIO = "pendulum_swingdown_sine_wind"
START, END, DURATION = 1.0, 1.5, 2.5
#: sender -> (the message it sends, the node that receives it, an override outside the DBC range
#: but inside the frame's bit field)
SENDERS = {"plant": ("PendulumState", "controller", ("theta_dot", 300.0)),
           "controller": ("PendulumCmd", "plant", ("u", 15.0))}
KINDS = ("drop", "delay", "corrupt_crc", "freeze_counter", "override", "silence")
#: two faults on one sender at once: (name, [(kind, start, end, extra keys)]); each is run on both senders
OVERLAPPING = (
    ("delay 300 ms + silence", [("delay", 1.0, 1.5, {"delay": 0.3}), ("silence", 1.2, 2.0, {})]),
    ("freeze_counter + drop", [("freeze_counter", 1.0, 1.5, {}), ("drop", 1.25, 1.75, {})]),
    ("freeze_counter, freeze_counter back to back", [("freeze_counter", 1.0, 1.25, {}),
                                                     ("freeze_counter", 1.25, 1.5, {})]),
    ("freeze_counter, 1 frame, freeze_counter", [("freeze_counter", 1.0, 1.25, {}),
                                                 ("freeze_counter", 1.26, 1.5, {})]),
)
DETECTION = ("crc_error", "counter_repeat", "counter_jump", "counter_wrong_sequence", "out_of_range",
             "deadline_miss", "timeout")


def fault(kind: str, sender: str, start: float = START, end: float = END, **extra: float) -> dict:
    message, _, (signal, value) = SENDERS[sender]
    f: dict = {"kind": kind, "start": start, "end": end}
    if kind == "silence":
        f["sender"] = sender
    else:
        f["message"] = message
    if kind == "delay":
        f["delay"] = 0.03
    if kind == "override":
        f.update(signal=signal, value=value)
    f.update(extra)
    return f


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def _log_fields(buf: bytes) -> dict[int, bytes | int]:
    """The top-level fields of a protobuf message (foxglove.Log: 3 message, 4 name, 5 file)."""
    out: dict[int, bytes | int] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            out[number], i = _varint(buf, i)
        elif wire == 2:
            n, i = _varint(buf, i)
            out[number], i = buf[i:i + n], i + n
        elif wire in (1, 5):
            i += 8 if wire == 1 else 4
        else:
            raise ValueError(f"protobuf wire type {wire} in a foxglove.Log")
    return out


def recorded_events(mcap: Path) -> list[dict]:
    """The run's events as recorded: t (s, the log time), node, kind, message, detail. The
    recorder's own ``run_start`` mark (not an event of the run: summary.json does not count it)
    is left out."""
    from mcap.reader import make_reader

    events = []
    with open(mcap, "rb") as f:
        for _, _, msg in make_reader(f, validate_crcs=True).iter_messages(topics=["/events"]):
            fields = _log_fields(msg.data)
            text = bytes(fields.get(3, b"")).decode()
            node, message = bytes(fields.get(4, b"")).decode(), bytes(fields.get(5, b"")).decode()
            rest = text[len(node) + 2:]  # "<node>: <kind>[ <message>][: <detail>]"
            kind = rest.split(" ", 1)[0].split(":", 1)[0]
            head = f"{kind} {message}" if message else kind
            detail = rest[len(head) + 2:] if rest.startswith(head + ": ") else ""
            if kind == "run_start":
                continue
            events.append({"t": round(msg.log_time / 1e9, 6), "node": node, "kind": kind, "message": message,
                           "detail": detail})
    return events


def measure(events: list[dict], receiver: str, start: float = START, end: float = END) -> dict:
    """Detection, reaction and recovery of the receiving node (module docstring) for faults acting
    over [start, end)."""
    START, END = start, end  # noqa: N806 (the module's window unless the case has its own)
    mine = [e for e in events if e["node"] == receiver]
    ms = lambda t, t0: round((t - t0) * 1000)  # noqa: E731
    det = next((e for e in mine if e["kind"] in DETECTION and e["t"] >= START - 1e-9), None)
    during = [e for e in mine if START - 1e-9 <= e["t"] < END - 1e-9]
    after = [e for e in mine if e["t"] >= END - 1e-9]
    first = lambda es, kind: next((e for e in es if e["kind"] == kind), None)  # noqa: E731
    hold, safe = first(during, "hold"), first(during, "safe_action")
    rec, normal = first(after, "recovered"), first(after, "normal")
    kinds = sorted({e["kind"] for e in mine if e["kind"] in DETECTION and e["t"] >= START - 1e-9})
    return {
        "detection": None if det is None else {"kind": det["kind"], "t": det["t"], "after_start_ms": ms(det["t"], START)},
        "detected_kinds": kinds,
        "hold_after_start_ms": None if hold is None else ms(hold["t"], START),
        "safe_after_start_ms": None if safe is None else ms(safe["t"], START),
        "normals_during": sum(e["kind"] == "normal" for e in during),
        "timeouts": sum(e["kind"] == "timeout" for e in mine),
        "recovered_after_end_ms": None if rec is None else ms(rec["t"], END),
        "recovered_detail": "" if rec is None else rec["detail"],
        "normal_after_end_ms": None if normal is None else ms(normal["t"], END),
    }


def run_case(kind: str, sender: str, out_dir: Path) -> dict:
    from scenarios.engine import run_scenario

    run_scenario(SCENARIO, controller="pd", out_dir=out_dir, overrides={
        "duration": DURATION, "controller": {"kp": [5.0, 1.0]}, "faults": [fault(kind, sender)]})
    message, receiver, _ = SENDERS[sender]
    return {"kind": kind, "sender": sender, "message": message, "receiver": receiver,
            **measure(recorded_events(out_dir / "run.mcap"), receiver)}


def run_overlapping(name: str, parts: list[tuple[str, float, float, dict]], sender: str, out_dir: Path) -> dict:
    """One OVERLAPPING case: its faults on `sender`, measured over the union of their windows."""
    from scenarios.engine import run_scenario

    faults = [fault(kind, sender, start, end, **extra) for kind, start, end, extra in parts]
    start, end = min(p[1] for p in parts), max(p[2] for p in parts)
    run_scenario(SCENARIO, controller="pd", out_dir=out_dir, overrides={
        "duration": DURATION, "controller": {"kp": [5.0, 1.0]}, "faults": faults})
    message, receiver, _ = SENDERS[sender]
    windows = " + ".join(f"`{k}`" + (f" {x['delay'] * 1000:g} ms" if "delay" in x else "") + f" [{a:g}, {b:g})"
                         for k, a, b, x in parts)
    return {"kind": name, "faults": windows, "start": start, "end": end, "sender": sender, "message": message,
            "receiver": receiver, **measure(recorded_events(out_dir / "run.mcap"), receiver, start, end)}


def matrix() -> list[dict]:
    """The single faults' rows, then the overlapping ones' (``faults`` names their windows)."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="toast_fault_matrix_") as tmp:
        for kind in KINDS:
            for sender in SENDERS:
                rows.append(run_case(kind, sender, Path(tmp) / f"{kind}_{sender}"))
        for i, (name, parts) in enumerate(OVERLAPPING):
            for sender in SENDERS:
                rows.append(run_overlapping(name, parts, sender, Path(tmp) / f"overlap{i}_{sender}"))
    return rows


def _ms(v: int | None, sign: str = "+") -> str:
    return "-" if v is None else f"{sign}{v} ms"


def markdown(rows: list[dict]) -> str:
    """The single faults' table; the overlapping faults' table after it (first column: the faults
    and their windows, times after the first start and the last end)."""
    single = [r for r in rows if "faults" not in r]
    overlapping = [r for r in rows if "faults" in r]
    tables = ([_table(single, "fault")] if single else []) + \
        ([_table(overlapping, "faults (windows, s)")] if overlapping else [])
    return "\n\n".join(tables)


def _table(rows: list[dict], first: str) -> str:
    lines = [f"| {first} | sender (message) -> receiver | detection (first event, after start) | events seen | "
             "timeouts | reaction (after start) | recovery (after end) | recovery condition |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        d = r["detection"]
        det = "none" if d is None else f"`{d['kind']}` {_ms(d['after_start_ms'])}"
        reaction = ", ".join(x for x in (
            f"hold {_ms(r['hold_after_start_ms'])}" if r["hold_after_start_ms"] is not None else "",
            f"safe {_ms(r['safe_after_start_ms'])}" if r["safe_after_start_ms"] is not None else "") if x) or "none"
        if r["normals_during"]:
            reaction += f" ({r['normals_during']} return(s) to normal inside the window)"
        recovery = (f"normal {_ms(r['normal_after_end_ms'])}" if r["normal_after_end_ms"] is not None
                    else "no mode change") + (f", `recovered` {_ms(r['recovered_after_end_ms'])}"
                                              if r["recovered_after_end_ms"] is not None else "")
        cond = r["recovered_detail"] or ("first valid frame" if r["normal_after_end_ms"] is not None else "-")
        lines.append(f"| {r.get('faults') or '`' + r['kind'] + '`'} | {r['sender']} ({r['message']}) -> {r['receiver']} | {det} | "
                     f"{', '.join(r['detected_kinds']) or '-'} | {r['timeouts']} | {reaction} | {recovery} | {cond} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m tools.fault_matrix", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="also write the measured rows as JSON")
    args = ap.parse_args(argv)
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    rows = matrix()
    print(f"{SCENARIO} [pd], {DURATION:g} s, each single fault in [{START:g}, {END:g}) s, default [supervision]\n")
    print(markdown(rows))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
