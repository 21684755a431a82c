"""The ``cm4rasse`` command line: its commands are the models of :mod:`server.commands`, their
options generated from them (:mod:`server.cli_options`); this module holds the bodies.

A body is thin: it calls the package that owns the work, so a run started here and one started
from the dashboard (a job runs ``python -m server.cli`` with the same options) are the same code.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from recordings import RecordingError
from server.cli_options import (
    InvalidOptions,
    Under,
    add_command,
    add_fields,
    marker,
    parse_model,
    resolve,
)
from server.commands import (
    ALIASES,
    GROUPS,
    TREE,
    AutolabelJob,
    CalibrateJob,
    CollectJob,
    Command,
    DeployedStack,
    EvalDetectorJob,
    EvaluateJob,
    LabelSimulatedJob,
    PartCheckCommand,
    PretrainDetectorJob,
    RecordingsInfoCommand,
    ReplayCommand,
    ReproduceJob,
    ServeCommand,
    SnapshotCommand,
    TeachJob,
    TrainClassifierJob,
    TrainDetectorJob,
    TrainPolicyJob,
    command_path,
)
from workcell.errors import Cm4rasseError, ConfigError
from workcell.task_geometry import TaskKind


def default_home() -> Path:
    return Path(os.environ.get("CM4RASSE_HOME", "./cm4rasse-home"))


@dataclass(frozen=True)
class Run:
    """What a body gets besides its command's options: the workspace and the run options."""

    home: Path
    json: bool = False
    out: Path | None = None
    progress: str = "bar"
    record_dir: Path | None = None

    def path(self, command: Command, field: str) -> str | None:
        """A workspace field of ``command`` as a path (a name under HOME, or a path as given)."""
        under = marker(type(command).model_fields[field], Under)
        return resolve(self.home, getattr(command, field), under)

    def print(self, result: dict, text: str | None = None) -> None:
        """The result: one JSON document with ``--json``, else ``text`` (or indented JSON)."""
        print(json.dumps(result) if self.json else text or json.dumps(result, indent=1))


def _progress(mode: str):
    """Progress of a long job: a bar on stderr, or JSON lines on stdout for the job runner."""

    def report(done: int, total: int, trial: dict | None = None) -> None:
        """``trial``: what the item just done found (an evaluation's trial), in its line."""
        if mode == "json":
            line = {"progress": done / total, "done": done, "total": total}
            print(json.dumps(line if trial is None else {**line, "trial": trial}), flush=True)
        else:
            bar = "#" * round(30 * done / total)
            print(
                f"\r[{bar:<30}] {done}/{total}",
                end="\n" if done == total else "",
                file=sys.stderr,
                flush=True,
            )

    return report


def _rows(mode: str, text: Callable[[dict], str]) -> Callable[[dict], None]:
    """Progress rows (an epoch, an episode, a stage): JSON lines, or ``text(row)`` on stderr."""

    def report(row: dict) -> None:
        if mode == "json":
            print(json.dumps(row), flush=True)
        else:
            print(text(row), file=sys.stderr, flush=True)

    return report


# ---------------------------------------------------------------------- task and cell
def _snapshot(c: SnapshotCommand, r: Run) -> int:
    from workcell.snapshot import write_snapshots

    assert r.out is not None  # required by its run options
    tasks = [TaskKind(c.task)] if c.task != "all" else list(TaskKind)
    paths = [str(p) for t in tasks for p in write_snapshots(r.out, t)]
    r.print({"written": paths}, "\n".join(paths))
    return 0


def _teach(c: TeachJob, r: Run) -> int:
    """The scripted demonstration of a built-in task or of a part file; the spec (and a new
    part's file beside it) under ``HOME/tasks``."""
    from policy.task.teaching import teach_scripted
    from workcell.parts import builtin_part, load_part

    part_file = r.path(c, "part")
    part = load_part(Path(part_file)) if part_file else builtin_part(TaskKind(c.task))
    spec = teach_scripted(part)
    out = r.out or r.home / "tasks" / f"{part.name}.json"
    spec.save(out)
    r.print({"written": str(out), "part": spec.part_ref}, str(out))
    return 0


def _part_check(c: PartCheckCommand, r: Run) -> int:
    """Read and validate a part file; what it builds, or the one line that says why not."""
    from workcell.parts import load_part

    part = load_part(Path(c.file))
    fit = part.fit
    summary = {
        "name": part.name,
        "bore_on": "board" if part.kind is TaskKind.PEG else "part",
        "clearance_mm": round(fit.gap * 1e3, 6),
        "largest_play_mm": round(fit.largest_play * 1e3, 6),
        "depth_mm": round(fit.depth * 1e3, 6),
        "lead_in_mm": round(fit.lead_in * 1e3, 6),
        "sha256": part.digest,
    }
    r.print(summary, "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 0


def _task(c: EvaluateJob | CollectJob, r: Run) -> tuple[TaskKind, str | None]:
    """The task's kind and the spec it implies: ``spec`` if given, else a taught task's."""
    from policy.task.task_spec import find_task

    kind, path = find_task(r.home / "tasks", c.task)
    return kind, r.path(c, "spec") or (str(path) if path else None)


# ---------------------------------------------------------------------- dataset
def _collect(c: CollectJob, r: Run) -> int:
    from policy.experiments.embodied_collection import CollectionConfig, run_collection
    from policy.task.scene_file import load_scene

    variation = load_scene(r.path(c, "scene") or c.scene).variation
    cfg = CollectionConfig(c.points, c.poses, c.seed, variation=variation)
    task, spec = _task(c, r)
    result = run_collection(
        r.home,
        task,
        cfg,
        c.dataset_name(),
        spec,
        c.record,
        _progress(r.progress),
        c.overwrite,
    )
    r.print(result)
    return 0


def _label(c: LabelSimulatedJob, r: Run) -> int:
    from perception.workflow.labelling_steps import label_simulated

    r.print(label_simulated(r.home / "datasets" / c.dataset, c.k, c.sigma, c.seed))
    return 0


def _calibrate(c: CalibrateJob, r: Run) -> int:
    from perception.workflow import labelling_steps as steps

    root = r.home / "datasets" / c.dataset
    if c.refine_global is None:
        r.print(steps.calibrate_dataset(root))
        return 0
    attention = r.path(c, "refine_attention")
    result = steps.refine_calibration(
        root,
        Path(str(r.path(c, "refine_global"))),
        Path(attention) if attention else None,
        progress=_progress(r.progress),
    )
    r.print(result)
    return 0


def _autolabel(c: AutolabelJob, r: Run) -> int:
    from perception.workflow.labelling_steps import autolabel_dataset

    r.print(autolabel_dataset(r.home / "datasets" / c.dataset, c.val_fraction, c.seed))
    return 0


# ---------------------------------------------------------------------- detector
def _epoch(row: dict) -> str:
    return (
        f"epoch {row['epoch']:3d}/{row['epochs']}  loss {row['loss']:.4f}  {row['seconds']:.1f} s"
    )


def _detector_training(c: PretrainDetectorJob | TrainDetectorJob, r: Run) -> tuple[Any, ...]:
    """What both trainings take: the training config, the task's S_uncon, and the run's name,
    width, freshness and epoch report (keywords)."""
    import torch

    from perception.dataset.directory import Dataset
    from perception.detector.train import TrainConfig
    from policy.task.task_spec import load_builtin

    torch.set_num_threads(c.threads)
    if isinstance(c, PretrainDetectorJob):
        task = c.task  # whose S_uncon the rendered boards are placed in
    else:
        task = Dataset.load(r.home / "datasets" / c.dataset).task
    s = load_builtin(TaskKind(task)).s_uncon
    s_uncon = ((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi))
    train = TrainConfig(epochs=c.epochs, batch_size=c.batch_size, lr=c.lr, seed=c.seed)

    def report(row: dict) -> None:
        json_row = row | {"progress": row["epoch"] / row["epochs"]}
        _rows(r.progress, _epoch)(json_row if r.progress == "json" else row)

    run = {"name": c.run_name(), "width": c.width, "fresh": c.fresh, "progress": report}
    return train, s_uncon, run


def _pretrain(c: PretrainDetectorJob, r: Run) -> int:
    from perception.workflow.detector_runs import pretrain
    from perception.workflow.pretraining_set import SyntheticConfig
    from policy.task.task_spec import load_builtin

    train, s_uncon, run = _detector_training(c, r)
    synthetic = SyntheticConfig(samples=c.samples, boards=c.boards, seed=c.seed)
    bottlenecks = {t: load_builtin(t).key_poses["bottleneck"] for t in TaskKind}
    result = pretrain(
        r.home,
        c.view,
        synthetic,
        train,
        s_uncon,
        bottlenecks,
        render_progress=_progress(r.progress),
        **run,
    )
    r.print(result)
    return 0


def _train_detector(c: TrainDetectorJob, r: Run) -> int:
    from perception.workflow.detector_runs import train_on_dataset

    train, s_uncon, run = _detector_training(c, r)
    result = train_on_dataset(
        r.home,
        c.dataset,
        c.view,
        train,
        s_uncon,
        r.path(c, "init"),
        augment_to=c.augment_to,
        **run,
    )
    r.print(result)
    return 0


def _eval_detector(c: EvalDetectorJob, r: Run) -> int:
    import torch

    from perception.workflow.detector_runs import evaluate_on_dataset

    torch.set_num_threads(c.threads)
    model = str(r.path(c, "model"))
    r.print(evaluate_on_dataset(r.home, c.dataset, model, c.split, r.path(c, "calibration")))
    return 0


# ---------------------------------------------------------------------- policy
def _train_classifier(c: TrainClassifierJob, r: Run) -> int:
    """Baseline 2's eye-in-hand offset classifier on a dataset's own images."""
    import torch

    from perception.offset_classifier import OffsetClassifierConfig, train_offset_classifier

    torch.set_num_threads(c.threads)
    cfg = OffsetClassifierConfig(epochs=c.epochs, seed=c.seed)
    out = r.home / "models" / c.run_name()
    meta = train_offset_classifier(r.home / "datasets" / c.dataset, out, cfg)
    r.print({"out": str(out), **meta})
    return 0


def _evaluate(c: EvaluateJob, r: Run) -> int:
    from policy.experiments.evaluation import EvalConfig, evaluate, write_json

    task, spec = _task(c, r)
    record = r.record_dir or r.home / "recordings" / f"evaluate-{time.strftime('%Y%m%d-%H%M%S')}"
    cfg = EvalConfig(
        task=task,
        method=c.method,
        pose_source=c.pose_source,
        error_mm=c.error_mm,
        trials=c.trials,
        seed=c.seed,
        spec_path=spec,
        record_dir=str(record) if c.record else None,
        record_images=c.record_images,
        cell=c.cell,
        model=r.path(c, "classifier") or r.path(c, "policy"),
        detector=r.path(c, "detector"),
        calibration=r.path(c, "calibration"),
        attention_detector=r.path(c, "attention_detector"),
        scene=r.path(c, "scene"),
        localisation=c.localisation,
    )
    result = evaluate(cfg, workers=c.workers, progress=_progress(r.progress))
    if r.out is not None:
        write_json(r.out, result)
    s = result["summary"]
    steps = f"{s['steps_mean']:.1f} ± {s['steps_std']:.1f}" if s["steps_mean"] is not None else "—"
    r.print(
        s,
        f"{cfg.task} {cfg.method} error {cfg.error_mm} mm: success {s['success_rate']:.3f} "
        f"(95% CI {s['success_ci95'][0]:.3f}–{s['success_ci95'][1]:.3f}) "
        f"over {s['trials']} trials, steps {steps}, failures {s['failures'] or 'none'}",
    )
    return 0


def _training_attention(c: TrainPolicyJob, r: Run) -> str | None:
    """The detector whose crops the residual trains on: for a method that reads the attention
    crop, the one named, or (``auto``) the task's newest fine-tuned attention detector;
    ``oracle``, and every method that reads no crop, train on the simulator's box (none)."""
    from policy.residual.methods import method
    from policy.residual.observation import ImageInput

    if c.attention_detector == "oracle" or method(c.method).image is not ImageInput.ATTENTION:
        return None
    if c.attention_detector != "auto":
        return r.path(c, "attention_detector")
    from perception.workflow.detector_runs import task_detector

    found = task_detector(r.home, "attention", c.task)
    if found is None:
        raise ConfigError(
            f"no attention detector for the {c.task} in {r.home / 'models'}: train one "
            "(cm4rasse detector train --view attention) or name one with --attention-detector; "
            "--attention-detector oracle trains on the simulator's box instead (an ablation)"
        )
    return str(found)


def _train_policy(c: TrainPolicyJob, r: Run) -> int:
    from policy.residual.agent import AgentConfig
    from policy.residual.training import TrainConfig, set_threads, train

    set_threads(c.threads)
    agent = AgentConfig(
        gradient_steps=c.gradient_steps,
        learning_starts=c.learning_starts,
        shared_encoder=c.shared_encoder,
    )
    cfg = TrainConfig(
        task=TaskKind(c.task),
        method=c.method,
        episodes=c.episodes,
        seed=c.seed,
        checkpoint_every=c.checkpoint_every,
        max_steps=c.max_steps,
        axes=tuple(c.axes.split(",")),
        agent=agent,
        attention_detector=_training_attention(c, r),
        pipelined=not c.sequential,
    )
    out = r.out or r.home / "policies" / c.run_name()

    def episode(row: dict) -> str:
        return (
            f"episode {row['episode']:4d}  reward {row['reward']:9.2f}  "
            f"success {row['success']}  E_r {1000 * row['E_r']:.1f} mm"
        )

    result = train(cfg, out, _rows(r.progress, episode), fresh=c.fresh)
    print(json.dumps({"out": str(out), **result}))
    return 0


def _reproduce(c: ReproduceJob, r: Run) -> int:
    from policy.experiments.reproduce import BUDGETS, reproduce

    report = _rows(r.progress, lambda row: f"stage {row['stage']}: {row['wall_s']:.0f} s")
    methods = tuple(c.methods)
    paths = [
        reproduce(TaskKind(c.task), r.home, BUDGETS[c.budget], report, methods, seed, c.seed)
        for seed in c.seeds
    ]
    out: dict[str, Any] = {"report": str(paths[0])}
    if len(paths) > 1:
        out = {"reports": list(map(str, paths)), "spread": _reproduction_spread(c, r, paths)}
    r.print(out, "\n".join(map(str, paths)))
    return 0


def _reproduction_spread(c: ReproduceJob, r: Run, reports: list[Path]) -> str:
    """The mean and range over the pipeline seeds' reports, written beside them."""
    from policy.experiments.report import spread

    results = [json.loads((p.parent / "results.json").read_text()) for p in reports]
    seeds = "-".join(map(str, c.seeds))
    path = r.home / "reports" / f"reproduce-{c.task}-{c.budget}-seeds{seeds}.json"
    path.write_text(json.dumps(spread(results), indent=1) + "\n")
    return str(path)


# ---------------------------------------------------------------------- recordings
def _recordings_info(c: RecordingsInfoCommand, r: Run) -> int:
    from recordings import info

    i = info(Path(c.file))
    if r.json:
        print(json.dumps({**i.__dict__, "duration": i.duration}))
        return 0
    state = {"truncated": "truncated (writer killed?)"}.get(i.state, i.state)
    print(f"{i.path}: {state}, {i.duration:.2f} s, {sum(i.counts.values())} messages")
    for topic, n in sorted(i.counts.items()):
        print(f"  {topic:28} {i.schemas.get(topic, ''):28} {n:7d}")
    for name, values in i.metadata.items():
        print(f"  metadata {name}: " + ", ".join(f"{k}={v}" for k, v in values.items()))
    return 0


LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _replay(c: ReplayCommand, r: Run) -> int:
    from server.replay.replay_view import replay

    if c.host not in LOOPBACK:  # viser has no authentication; serve relays it behind a token
        print(
            f"refusing to bind {c.host}: replay serves loopback only (for other machines,"
            " `cm4rasse serve --token` relays it)",
            file=sys.stderr,
        )
        return 2
    replay(Path(c.file), c.host, c.port, r.progress)
    return 0


# ---------------------------------------------------------------------- the dashboard
def _live_stack(home: Path, stack: DeployedStack):
    """The live cell's detectors and policy from the deployed-stack options, checked before
    starting."""
    from server.live.protocol import LiveStack

    run = Run(home)
    live = LiveStack(
        detector=run.path(stack, "detector"),
        calibration=run.path(stack, "calibration"),
        attention_detector=run.path(stack, "attention_detector"),
        policy=run.path(stack, "policy"),
    )
    live.check()
    return live


def add_stack_options(parser: argparse.ArgumentParser) -> None:
    """The deployed stack's options (``--detector --calibration --attention-detector
    --policy``), as every command that runs a cell takes them, on a script's own parser."""
    group = parser.add_argument_group("the deployed stack (names under HOME, or paths)")
    add_fields(group, DeployedStack)
    if not any(a.dest == "home" for a in parser._actions):
        group.add_argument("--home", type=Path, default=default_home(), help="workspace")


def stack_config(args: argparse.Namespace) -> dict[str, str | None]:
    """The stack that :func:`add_stack_options` parsed, as ``EvalConfig``'s fields (paths; the
    residual's run is its ``model``)."""
    stack = parse_model(DeployedStack, args)
    run = Run(args.home)
    paths = {f: run.path(stack, f) for f in ("detector", "calibration", "attention_detector")}
    return {**paths, "model": run.path(stack, "policy")}


class TokenRefused(ValueError):
    """The serve flags give no usable token for the address, or a token where none may be."""


def _token(c: ServeCommand) -> tuple[str | None, bool]:
    """The dashboard's token from ``--token-file``, ``CM4RASSE_TOKEN`` or ``--token`` (in that
    order), else a random one on loopback, or none with ``--no-token`` on loopback; and
    whether it was made here (and so is shown in the URL printed)."""
    loopback = c.host in LOOPBACK
    if c.no_token:
        if not loopback:
            raise TokenRefused(
                f"refusing --no-token on {c.host}: only loopback may go without a token"
            )
        return None, False
    token = os.environ.get("CM4RASSE_TOKEN") or c.token
    if c.token_file:
        try:
            token = Path(c.token_file).read_text().strip()
        except (OSError, UnicodeDecodeError) as e:
            raise TokenRefused(f"cannot read --token-file: {e}") from None
        if not token:
            raise TokenRefused(f"--token-file {c.token_file} is empty")
    if token:
        return token, False
    if not loopback:
        raise TokenRefused(
            f"refusing to bind {c.host} without a token (--token-file, CM4RASSE_TOKEN or --token)"
        )
    return secrets.token_urlsafe(32), True


def _serve(c: ServeCommand, r: Run) -> int:
    import uvicorn

    from server.app import create_app
    from server.guard import allowed_hosts
    from server.job_process import Budget
    from server.jobs import JobRunner
    from server.live.live_view import LiveView
    from server.replay.replay_host import ReplayHost

    try:
        token, made = _token(c)
        allowed_hosts(c.allow_host)
        budget = Budget.sharing(c.job_nice, c.job_cores)
        stack = _live_stack(r.home, c)
    except (ValueError, Cm4rasseError) as e:  # TokenRefused too
        print(f"cm4rasse serve: {e}", file=sys.stderr)
        return 2
    runner = JobRunner(r.home, budget=budget)
    # The 3D views listen on loopback only: other machines reach them through the app's
    # token-checked relay (server.viser_proxy), as viser has no authentication of its own.
    live = LiveView(
        "127.0.0.1",
        c.viser_port,
        TaskKind(c.task),
        c.speed,
        r.home / "recordings" if c.record else None,
        r.home / "tasks",
        runs_dir=r.home / "policies",
        stack=stack,
    )
    with live as view:
        replays = ReplayHost("127.0.0.1", c.replay_port)
        app = create_app(runner, token, view.server.get_port(), replays, c.allow_host)
        print(
            f"cm4rasse dashboard on {_dashboard_url(c, token if made else None)}  (3D view "
            "at /viser/live/, Ctrl-C to stop)",
            flush=True,
        )
        # SIGTERM stops like Ctrl-C: uvicorn shuts down, then re-raises the signal it caught,
        # and this handler turns it into KeyboardInterrupt so that the jobs, the live cell and
        # its recording are closed here rather than killed by the default handler.
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            uvicorn.run(app, host=c.host, port=c.port, log_level="warning")
        except KeyboardInterrupt:
            pass
        finally:
            runner.shutdown()
    return 0


def _dashboard_url(c: ServeCommand, token: str | None) -> str:
    """The URL to open: with ``?token=`` when the token is shown (one made for this run)."""
    host = f"[{c.host}]" if ":" in c.host else c.host
    return f"http://{host}:{c.port}/" + (f"?token={token}" if token else "")


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


# ---------------------------------------------------------------------- the parser
BODIES: dict[type[Command], Callable[[Any, Run], int]] = {
    ReproduceJob: _reproduce,
    ServeCommand: _serve,
    SnapshotCommand: _snapshot,
    TeachJob: _teach,
    PartCheckCommand: _part_check,
    CollectJob: _collect,
    LabelSimulatedJob: _label,
    CalibrateJob: _calibrate,
    AutolabelJob: _autolabel,
    PretrainDetectorJob: _pretrain,
    TrainDetectorJob: _train_detector,
    EvalDetectorJob: _eval_detector,
    TrainPolicyJob: _train_policy,
    EvaluateJob: _evaluate,
    TrainClassifierJob: _train_classifier,
    RecordingsInfoCommand: _recordings_info,
    ReplayCommand: _replay,
}


def _add(sub, name: str, model: type[Command], hidden: bool = False) -> None:
    """One command: its options from ``model``, ``--home`` after it too (where it wins)."""
    doc = " ".join((model.__doc__ or "").split())
    help_ = {} if hidden else {"help": doc.split(". ")[0].split("; ")[0]}
    parser = sub.add_parser(name, description=doc, **help_)
    add_command(parser, model, model.run)
    parser.add_argument(
        "--home", type=Path, default=argparse.SUPPRESS, help="workspace (as before the command)"
    )
    path = " ".join(command_path(model))
    parser.set_defaults(cm_model=model, cm_name=path, cm_alias=name if hidden else None)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cm4rasse",
        description="A simulated UR5e cell that finds an unfixtured board and inserts a part "
        "with a 0.1 mm gap, by cognitive manipulation; every step of its pipeline, and the "
        "dashboard.",
    )
    p.add_argument("--home", type=Path, default=default_home(), help="workspace directory")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, node in TREE.items():
        if isinstance(node, dict):
            group = sub.add_parser(name, help=GROUPS[name], description=GROUPS[name])
            inner = group.add_subparsers(dest="subcommand", required=True, metavar="COMMAND")
            for leaf, model in node.items():
                _add(inner, leaf, model)
        else:
            _add(sub, name, node)
    for old, (group, leaf) in ALIASES.items():
        node = TREE[group]
        assert isinstance(node, dict)
        _add(sub, old, node[leaf], hidden=True)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.cm_alias:
        print(
            f"cm4rasse {args.cm_alias} is now `cm4rasse {args.cm_name}` (the old name goes "
            "in 0.5)",
            file=sys.stderr,
        )
    run = Run(
        args.home,
        getattr(args, "json", False),
        getattr(args, "out", None),
        getattr(args, "progress", "bar"),
        getattr(args, "record_dir", None),
    )
    try:
        command = parse_model(args.cm_model, args)
        return BODIES[args.cm_model](command, run)
    except InvalidOptions as e:
        print(f"cm4rasse {args.cm_name}: {e}", file=sys.stderr)
        return 2
    except (Cm4rasseError, RecordingError) as e:
        print(f"cm4rasse {args.cm_name}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
