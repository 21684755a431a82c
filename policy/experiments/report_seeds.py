"""The report-seed protocol: figures for a table are measured on trials nobody tuned on.

Development — choosing a threshold, a budget, a solver setting — uses seeds below
:data:`DEVELOPMENT_LIMIT`. A figure that goes into a table of BENCHMARKS is measured with
``--seed report``, the release's :data:`REPORT_SEED` (≥ the limit, fixed when the release's
thresholds were frozen and never run while developing), with a development seed's figure
printed beside it. Trial ``i`` of seed ``S`` draws from ``default_rng([S, i])``, so the two
seeds' trials share nothing.

Thresholds are frozen before a report run: :func:`thresholds` gathers every tuned value a
trial's outcome depends on, :func:`fingerprint` hashes them, and ``frozen_thresholds.json``
(beside this module) holds the fingerprint they had when the release's report seed was
drawn. Every evaluation records the fingerprint it ran with and whether it matches the
frozen one (:func:`protocol`); a report figure whose fingerprint is not the frozen one was
measured after a threshold moved and is not a report figure. Changing a threshold therefore
means re-freezing (``python -m policy.experiments.report_seeds --freeze``, which draws a new
report seed) and re-measuring every report figure.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import secrets
from dataclasses import asdict, dataclass
from pathlib import Path

from perception.localisation import INCONSISTENT_PX
from policy.skills.coarse_planner import PlannerConfig
from policy.skills.deployment import SETTLED, SafetyLimits
from workcell.errors import ConfigError
from workcell.scene import PhysicsConfig
from workcell.workcell import WorkcellConfig

DEVELOPMENT_LIMIT = 100_000
FROZEN = Path(__file__).with_name("frozen_thresholds.json")
#: The seed a development figure beside a report figure uses (Table III's historical seed).
DEVELOPMENT_SEED = 11


@dataclass(frozen=True)
class Frozen:
    """What ``frozen_thresholds.json`` holds."""

    release: str
    report_seed: int
    fingerprint: str
    thresholds: dict
    frozen_on: str


def load_frozen(path: Path = FROZEN) -> Frozen:
    try:
        return Frozen(**json.loads(Path(path).read_text()))
    except (OSError, ValueError, TypeError) as e:
        raise ConfigError(f"{path}: not a frozen-thresholds file ({e})") from None


REPORT_SEED = load_frozen().report_seed


def parse_seed(text: str | int) -> int:
    """A seed from the command line: an integer, ``report`` (:data:`REPORT_SEED`) or ``dev``
    (:data:`DEVELOPMENT_SEED`)."""
    if text == "report":
        return REPORT_SEED
    if text == "dev":
        return DEVELOPMENT_SEED
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"seed must be an integer, 'report' or 'dev', not {text!r}"
        ) from None
    if seed < 0:
        raise argparse.ArgumentTypeError("seed must be ≥ 0")
    return seed


def seed_kind(seed: int) -> str:
    """``development`` below :data:`DEVELOPMENT_LIMIT`, else ``report``."""
    return "development" if seed < DEVELOPMENT_LIMIT else "report"


def thresholds() -> dict:
    """Every tuned value a trial's outcome depends on: the safety limits and c1's margin, c4's
    settle test, the localisation's consistency limit, the planner, the physics (the
    line-search budget among it) and the monitors' wrench filter."""
    return {
        "safety": asdict(SafetyLimits()),
        "c4_settled_m": SETTLED,
        "inconsistent_px": INCONSISTENT_PX,
        "planner": asdict(PlannerConfig()),
        "physics": asdict(PhysicsConfig()),
        "wrench_cutoff_hz": WorkcellConfig().wrench_cutoff_hz,
    }


def fingerprint(values: dict) -> str:
    """A short hash of ``values`` (JSON with sorted keys; tuples as lists)."""
    text = json.dumps(values, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def protocol(seed: int) -> dict:
    """What an evaluation records about its seed: its kind, the thresholds' fingerprint it
    ran with, and whether that is the frozen one (a report figure is one only if it is)."""
    now, frozen = fingerprint(thresholds()), load_frozen()
    return {
        "seed": seed,
        "seed_kind": seed_kind(seed),
        "release": frozen.release,
        "thresholds": now,
        "frozen": now == frozen.fingerprint,
    }


def freeze(release: str, today: str, path: Path = FROZEN) -> Frozen:
    """Freeze today's thresholds under a new report seed drawn at random above the limit."""
    values = thresholds()
    seed = DEVELOPMENT_LIMIT + secrets.randbelow(900_000)
    frozen = Frozen(release, seed, fingerprint(values), values, today)
    path.write_text(json.dumps(asdict(frozen), indent=1, default=list) + "\n")
    return frozen


def main() -> None:
    import datetime
    from importlib.metadata import version

    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--freeze", action="store_true", help="freeze today's thresholds")
    a = ap.parse_args()
    seed = REPORT_SEED
    if a.freeze:
        release = ".".join(version("cm4rasse").split(".")[:2])
        seed = freeze(release, datetime.date.today().isoformat()).report_seed
    print(json.dumps(protocol(seed), indent=1))


if __name__ == "__main__":
    main()
