"""Training a detector, from scratch or from pre-trained weights, in a run directory that
survives being killed.

A run directory (``HOME/models/NAME``) holds ``run.json`` (the detector and training configs,
the data, the initial weights, and the state: ``running`` or ``done``), ``checkpoint.pt``
(weights, optimiser and schedule after the last finished epoch), ``log.csv`` (one row per
epoch) and, when done, ``model.pt`` (``perception.detector.model``). Starting a run where one with
the same configs stopped resumes it after its last finished epoch; a directory made with other
configs is refused unless ``fresh``. AdamW with a linear warm-up and a cosine decay; each
epoch's shuffling and augmentation are seeded by ``(seed, epoch)``, so a resumed run sees the
data a straight run would.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from perception.detector.data import Augment, LabelledImage, batches
from perception.detector.model import MODEL_FILE, Detector, load_torch, save_torch
from perception.detector.network import CenterNetLite, DetectorConfig
from perception.detector.targets import detection_loss
from perception.errors import DetectorError
from perception.json_files import read_json, write_json_atomic
from workcell.errors import ConfigError

RUN = "run.json"
CHECKPOINT = "checkpoint.pt"
LOG = "log.csv"
LOG_FIELDS = ("epoch", "loss", "heat", "size", "offset", "lr", "seconds")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation of one detector training run."""

    epochs: int = 20
    batch_size: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: float = 0.05  # share of the steps with a linear warm-up
    seed: int = 0
    augment: Augment = field(default_factory=Augment)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not 0 < self.lr < 1:
            raise ConfigError("epochs and batch_size must be ≥ 1 and lr in (0, 1)")
        if not 0 <= self.warmup < 1:
            raise ConfigError("warmup must be in [0, 1)")


def _schedule(train: TrainConfig, steps: int) -> Callable[[int], float]:
    warm = max(1, round(train.warmup * steps))

    def factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warm) / max(1, steps - warm))))

    return factor


def _initial(cfg: DetectorConfig, init: Path | None, seed: int) -> CenterNetLite:
    """A fresh network (initialised with ``seed``), or one with the weights of the detector at
    ``init``."""
    torch.manual_seed(seed)
    net = CenterNetLite(cfg)
    if init is None:
        return net
    pre = Detector.load(init)
    same = (pre.cfg.view, pre.cfg.classes, pre.cfg.width) == (cfg.view, cfg.classes, cfg.width)
    if not same:
        raise DetectorError(
            f"{init}: a {pre.cfg.view} detector of width {pre.cfg.width} with "
            f"classes {pre.cfg.classes} cannot initialise this one"
        )
    net.load_state_dict(pre.net.state_dict())
    return net


def _run_record(cfg: DetectorConfig, train: TrainConfig, data: dict, init: Path | None) -> dict:
    """What makes a run, as ``run.json`` holds it (JSON types: tuples become lists)."""
    record = {
        "schema": "cm4rasse.detector-run/1",
        "detector": cfg.to_json(),
        "train": asdict(train),
        "data": data,
        "init": str(init) if init else None,
    }
    return json.loads(json.dumps(record))


def _prepare(run_dir: Path, record: dict, fresh: bool) -> dict | None:
    """The previous run's ``run.json`` if it is this run, else None; refuses another run."""
    if fresh:
        shutil.rmtree(run_dir, ignore_errors=True)
    if not (run_dir / RUN).exists():
        return None
    previous = read_json(run_dir / RUN, DetectorError, "detector run")
    if not isinstance(previous, dict) or {k: previous.get(k) for k in record} != record:
        raise DetectorError(
            f"{run_dir}: holds a run with other configs or data; "
            "choose another name, or pass --fresh to replace it"
        )
    return previous


def train_detector(
    run_dir: Path,
    cfg: DetectorConfig,
    train: TrainConfig,
    items: list[LabelledImage],
    data: dict,
    init: Path | None = None,
    fresh: bool = False,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Train (or resume, or return the finished run) and write ``model.pt``; returns the
    run's summary. ``data`` describes ``items`` for ``run.json`` (where they came from)."""
    run_dir = Path(run_dir)
    record = _run_record(cfg, train, data, init)
    previous = _prepare(run_dir, record, fresh)
    if previous and previous.get("state") == "done":
        return previous["summary"]
    net = _initial(cfg, init, train.seed)
    opt = torch.optim.AdamW(net.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    per_epoch = math.ceil(len(items) / train.batch_size)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _schedule(train, train.epochs * per_epoch))
    start = 0
    if previous and (run_dir / CHECKPOINT).exists():
        ck = load_torch(run_dir / CHECKPOINT, "detector checkpoint")
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        sched.load_state_dict(ck["sched"])
        start = int(ck["epoch"])
    else:
        (run_dir / LOG).unlink(missing_ok=True)
    write_json_atomic(run_dir / RUN, record | {"state": "running"})
    t0 = time.perf_counter()
    for epoch in range(start, train.epochs):
        row = _epoch(net, opt, sched, items, cfg, train, epoch)
        state = {"net": net.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict()}
        save_torch(state | {"epoch": epoch + 1}, run_dir / CHECKPOINT)
        _log(run_dir / LOG, row)
        if progress:
            progress(row | {"epochs": train.epochs})
    summary = {
        "model": str(run_dir / MODEL_FILE),
        "epochs": train.epochs,
        "images": len(items),
        "resumed_at_epoch": start,
        "seconds": time.perf_counter() - t0,
        "final_loss": _last_loss(run_dir / LOG),
    }
    Detector(cfg, net, meta=record).save(run_dir / MODEL_FILE)
    write_json_atomic(run_dir / RUN, record | {"state": "done", "summary": summary})
    return summary


def _epoch(net, opt, sched, items, cfg: DetectorConfig, train: TrainConfig, epoch: int) -> dict:
    rng = np.random.default_rng([train.seed, epoch])
    net.train()
    t0, sums, n = time.perf_counter(), {"loss": 0.0, "heat": 0.0, "size": 0.0, "offset": 0.0}, 0
    for x, targets in batches(items, cfg, train.batch_size, rng, train.augment):
        loss, parts = detection_loss(net(x), targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        sched.step()
        for k, v in ({"loss": float(loss.detach())} | parts).items():
            sums[k] += v
        n += 1
    row = {k: v / max(n, 1) for k, v in sums.items()}
    return {
        "epoch": epoch + 1,
        **row,
        "lr": sched.get_last_lr()[0],
        "seconds": time.perf_counter() - t0,
    }


def _log(path: Path, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, LOG_FIELDS)
        if new:
            w.writeheader()
        w.writerow({k: row[k] for k in LOG_FIELDS})


def _last_loss(path: Path) -> float | None:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["loss"]) if rows else None
