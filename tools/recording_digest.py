"""Digests of the library scenarios' recordings: the guard for refactorings that must not change
behaviour (same scenario and seed -> same can.log and run.mcap, apart from the recorded commit).

Each case runs a library scenario (shortened, the vehicle with fewer samples, so all of them run in
a few minutes) and hashes ``can.log``, every MCAP message (topic, log time, data), the attachments,
and the metadata records without ``commit`` and the ``versions`` record (which name the checkout and
the installed packages, not the behaviour). Run it before and after a change and compare::

    python3 -m tools.recording_digest --out /tmp/before.json
    ... change ...
    python3 -m tools.recording_digest --out /tmp/after.json --compare /tmp/before.json

A change that adds summary.json fields names them with ``--new-summary-keys steady,gain``.

Exit status 1 when a digest differs from the compared file.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

#: (scenario, controller or None for the scenario's own, overrides); short runs of every plant,
#: every controller family, the direct coupling, faults and a race restart.
CASES: list[tuple[str, str | None, dict]] = [
    ("pendulum_swingup_random_wind", None, {"duration": 3.0}),
    ("pendulum_swingup_random_wind", "high_gain", {"duration": 2.0}),
    ("pendulum_swingup_sine_wind", "none", {"duration": 2.0}),
    ("pendulum_swingup_dryden_wind", "low_gain", {"duration": 2.0}),
    ("pendulum_swingdown_random_wind", None, {"duration": 2.0}),
    ("pendulum_swingdown_sine_wind", "pd", {"duration": 2.0, "controller": {"kp": [5.0, 1.0]}}),
    ("pendulum_swingup_random_wind", "constant", {"duration": 2.5, "can": {"coupling": "direct"}}),
    ("pendulum_swingup_random_wind", "high_gain", {"duration": 2.0, "faults": [
        {"kind": "drop", "start": 0.5, "end": 0.7, "message": "PendulumState", "rate": 0.5},
        {"kind": "corrupt_crc", "start": 1.0, "end": 1.02, "message": "PendulumCmd"},
        {"kind": "freeze_counter", "start": 1.2, "end": 1.4, "message": "PendulumState"},
        {"kind": "silence", "start": 1.5, "end": 1.8, "sender": "controller"}]}),
    ("cartpole_swingup_random_wind", None, {"duration": 2.0}),
    ("cartpole_swingup_sine_wind", "high_gain", {"duration": 2.0}),
    ("cartpole_swingdown_random_wind", None, {"duration": 2.0}),
    ("cartpole_swingdown_sine_wind", "low_gain", {"duration": 2.0}),
    ("vehicle_lap_uniform", None, {"duration": 2.0, "controller": {"parameters": {"smppi": {"num_samples": 200}}}}),
    ("vehicle_race_evaluation", "high_gain", {"duration": 1.5, "controller": {"parameters": {
        "smppi": {"num_samples": 200}}}}),
    # a departure within a second (|d| > 2 cm): off_track, fmi3Reset, lap_reset
    ("vehicle_race_validation", "none", {"duration": 1.5, "race": {"departure_offset": 0.02},
                                         "controller": {"parameters": {"smppi": {"num_samples": 100}}}}),
]


def _mcap_digest(path: Path) -> str:
    from mcap.reader import make_reader

    h = hashlib.sha256()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, msg in reader.iter_messages(log_time_order=True):
            h.update(channel.topic.encode())
            h.update(msg.log_time.to_bytes(8, "little"))
            h.update(hashlib.sha256(msg.data).digest())
    with open(path, "rb") as f:
        for att in make_reader(f).iter_attachments():
            h.update(att.name.encode())
            h.update(hashlib.sha256(att.data).digest())
    with open(path, "rb") as f:
        for meta in make_reader(f).iter_metadata():
            if meta.name == "versions":
                continue
            items = {k: v for k, v in meta.metadata.items() if k != "commit"}
            h.update(json.dumps([meta.name, items], sort_keys=True).encode())
    return h.hexdigest()


def case_digest(scenario: str, controller: str | None, overrides: dict,
                new_summary_keys: tuple[str, ...] = ()) -> dict[str, str]:
    """``new_summary_keys``: summary.json fields added since the compared file was written; left out
    of the summary digest, so the comparison shows that the fields that were there are unchanged."""
    from scenarios.engine import run_scenario

    with tempfile.TemporaryDirectory(prefix="toast_digest_") as tmp:
        result = run_scenario(scenario, controller=controller, out_dir=tmp, overrides=overrides)
        summary = {k: v for k, v in result.summary.items()
                   if k not in ("wall_time_s", "cpu_time_s", "real_time_factor", "step_cost_us", "scenario_file",
                                *new_summary_keys)}
        return {"can_log": hashlib.sha256((Path(tmp) / "can.log").read_bytes()).hexdigest(),
                "mcap": _mcap_digest(Path(tmp) / "run.mcap"),
                "summary": hashlib.sha256(json.dumps(summary, sort_keys=True).encode()).hexdigest()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m tools.recording_digest", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write the digests to")
    ap.add_argument("--compare", type=Path, help="an earlier --out file; exit 1 on any difference")
    ap.add_argument("--new-summary-keys", default="", metavar="K1,K2",
                    help="summary.json fields added since the --compare file (left out of the summary digest)")
    args = ap.parse_args(argv)
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    digests = {}
    for i, (scenario, controller, overrides) in enumerate(CASES):
        key = f"{i:02d} {scenario} [{controller or 'default'}]"
        digests[key] = case_digest(scenario, controller, overrides,
                                   tuple(k for k in args.new_summary_keys.split(",") if k))
        print(key, digests[key]["mcap"][:16], flush=True)
    args.out.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    if args.compare is None:
        return 0
    before = json.loads(args.compare.read_text())
    bad = [k for k in sorted(set(before) | set(digests)) if before.get(k) != digests.get(k)]
    for k in bad:
        print(f"DIFFERS: {k}: {before.get(k)} -> {digests.get(k)}")
    print("identical" if not bad else f"{len(bad)} of {len(digests)} cases differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
