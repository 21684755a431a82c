"""The CPU one recordings listing costs the server (issue 23): ``RecordingIndex.json`` over a
workspace of finished recordings, as the dashboard's ``GET /api/recordings`` runs it, with
finished files in unchanged folders looked at in turns (``RECHECK_EVERY`` = 16, today's) and
with every file stat'ed at every listing (``RECHECK_EVERY`` = 1), side by side.

    python bench/recording_listing.py [--files 500] [--folders 25] [--rounds 5] [--json OUT]

The recordings are copies of one small finished MCAP, their files and folders dated a minute
back (settled, as a run's trials are once it ended). Each arm lists once to fill its index,
then ``--rounds`` rounds of 32 listings; the best round's CPU time (``time.process_time``) per
listing is reported, rounds alternating the arms.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from recordings import McapRecorder, timestamp
from server.replay import recording_list
from server.replay.recording_list import RecordingIndex

LISTINGS = 32  # per round
ARMS = {"in turns (16)": recording_list.RECHECK_EVERY, "every file stat'ed": 1}


def workspace(home: Path, files: int, folders: int) -> None:
    """``files`` finished recordings in ``folders`` folders, all dated a minute back."""
    first = home / "recordings" / "f000" / "t0000.mcap"
    with McapRecorder(first) as rec:
        for i in range(50):
            message = {"timestamp": timestamp(0.1 * i), "values": {"i": i}}
            rec.log("/scalars", "cm4rasse.Scalars", 0.1 * i, message)
        rec.metadata("session", {"kind": "evaluate", "task": "peg", "outcome": "success"})
    data, past = first.read_bytes(), time.time() - 60
    for n in range(files):
        path = home / "recordings" / f"f{n % folders:03d}" / f"t{n:04d}.mcap"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        os.utime(path, (past, past))
    for folder in (home / "recordings").iterdir():
        os.utime(folder, (past, past))


def cpu_ms(index: RecordingIndex, recheck_every: int) -> float:
    recording_list.RECHECK_EVERY = recheck_every
    start = time.process_time()
    for _ in range(LISTINGS):
        index.json()
    return 1000 * (time.process_time() - start) / LISTINGS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--files", type=int, default=500)
    p.add_argument("--folders", type=int, default=25)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="cm4rasse-listing-") as home:
        workspace(Path(home), a.files, a.folders)
        indexes = {arm: RecordingIndex(Path(home)) for arm in ARMS}
        for arm, every in ARMS.items():
            cpu_ms(indexes[arm], every)  # the first listing reads every file
        rounds: dict[str, list[float]] = {arm: [] for arm in ARMS}
        for _ in range(a.rounds):
            for arm, every in ARMS.items():
                rounds[arm].append(cpu_ms(indexes[arm], every))
        listed = len(indexes[next(iter(ARMS))].rows())
    result = {
        "files": a.files,
        "folders": a.folders,
        "listed": listed,
        "listings_per_round": LISTINGS,
        "cpu_ms_per_listing": {arm: min(v) for arm, v in rounds.items()},
        "rounds": rounds,
    }
    if a.json:
        a.json.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["cpu_ms_per_listing"]))


if __name__ == "__main__":
    main()
