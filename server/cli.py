"""The ``cm4rasse`` command line: one entry point, one subcommand per job.

Subcommands are thin: they parse arguments and call the package that owns the work, so a run
started here and one started from the dashboard are the same code.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import sys
from pathlib import Path

from policy.experiments.report_seeds import REPORT_SEED, parse_seed
from policy.residual.methods import METHODS
from recordings import RecordingError
from server.job_process import JOB_NICE
from workcell.errors import Cm4rasseError, ConfigError
from workcell.task_geometry import TaskKind


def default_home() -> Path:
    return Path(os.environ.get("CM4RASSE_HOME", "./cm4rasse-home"))


def _snapshot(args: argparse.Namespace) -> int:
    from workcell.snapshot import write_snapshots

    tasks = [TaskKind(args.task)] if args.task != "all" else list(TaskKind)
    paths = [str(p) for t in tasks for p in write_snapshots(Path(args.out), t)]
    if args.json:
        print(json.dumps({"written": paths}))
    else:
        print("\n".join(paths))
    return 0


def _seed_list(text: str) -> list[int]:
    """``0,1,2`` → [0, 1, 2]: distinct integer seeds ≥ 0."""
    try:
        seeds = [int(t) for t in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"seeds must be integers, like 0,1,2, not {text!r}"
        ) from None
    if min(seeds) < 0 or len(set(seeds)) < len(seeds):
        raise argparse.ArgumentTypeError("seeds must be distinct and ≥ 0")
    return seeds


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


def _teach(args: argparse.Namespace) -> int:
    """The scripted demonstration of a built-in task (``--builtin --task``) or of a part file
    (``--part``); the spec (and a new part's file beside it) under ``HOME/tasks``."""
    from policy.task.teaching import teach_scripted
    from workcell.parts import builtin_part, load_part

    if args.builtin == (args.part is not None) or args.builtin != (args.task is not None):
        raise ConfigError("teach takes --builtin --task TASK, or --part FILE")
    part = builtin_part(TaskKind(args.task)) if args.builtin else load_part(args.part)
    spec = teach_scripted(part)
    out = Path(args.out) if args.out else args.home / "tasks" / f"{part.name}.json"
    spec.save(out)
    print(json.dumps({"written": str(out), "part": spec.part_ref}) if args.json else out)
    return 0


def _part_check(args: argparse.Namespace) -> int:
    """Read and validate a part file; what it builds, or the one line that says why not."""
    from workcell.parts import load_part

    part = load_part(args.file)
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
    print(json.dumps(summary) if args.json else "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 0


def _collect(args: argparse.Namespace) -> int:
    from policy.experiments.embodied_collection import CollectionConfig, run_collection
    from policy.task.scene_file import load_scene

    variation = load_scene(args.scene).variation
    cfg = CollectionConfig(args.points, args.poses, args.seed, variation=variation)
    task, spec = _task(args)
    result = run_collection(
        args.home,
        task,
        cfg,
        args.dataset or f"{args.task}_embodied_{args.points}x{args.poses}_s{args.seed}",
        spec,
        not args.no_record,
        _progress(args.progress),
        args.overwrite,
    )
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


def _model(args: argparse.Namespace, name: str | None) -> str | None:
    """A detector model given by name (under HOME/models) or by path."""
    if not name:
        return None
    from perception.workflow.detector_runs import model_path

    return str(model_path(args.home, name))


def _task(args: argparse.Namespace) -> tuple[TaskKind, str | None]:
    """``--task``'s kind and the spec it implies: ``--spec`` if given, else a taught task's."""
    from policy.task.task_spec import find_task

    kind, path = find_task(args.home / "tasks", args.task)
    return kind, args.spec or (str(path) if path else None)


def _evaluate(args: argparse.Namespace) -> int:
    from policy.experiments.evaluation import EvalConfig, evaluate, write_json

    task, spec = _task(args)
    cfg = EvalConfig(
        task=task,
        method=args.method,
        pose_source=args.pose_source,
        error_mm=args.error_mm,
        trials=args.trials,
        seed=args.seed,
        spec_path=spec,
        record_dir=str(args.record) if args.record else None,
        record_images=args.record_images,
        cell=args.cell,
        model=_model(args, args.model) if args.method == "b2" else args.model,
        detector=_model(args, args.detector),
        calibration=str(args.calibration) if args.calibration else None,
        attention_detector=_model(args, args.attention_detector),
        scene=args.scene,
        localisation=args.localisation,
    )
    out = args.out
    if args.json not in (None, True):  # --json OUT, as before 0.4
        print("cm4rasse evaluate: --json OUT is now --out OUT", file=sys.stderr)
        out = Path(args.json)
    result = evaluate(cfg, workers=args.workers, progress=_progress(args.progress))
    if out is not None:
        write_json(out, result)
    s = result["summary"]
    if args.json is True:
        print(json.dumps(s))
        return 0
    steps = f"{s['steps_mean']:.1f} ± {s['steps_std']:.1f}" if s["steps_mean"] is not None else "—"
    print(
        f"{cfg.task} {cfg.method} error {cfg.error_mm} mm: success {s['success_rate']:.3f} "
        f"(95% CI {s['success_ci95'][0]:.3f}–{s['success_ci95'][1]:.3f}) "
        f"over {s['trials']} trials, "
        f"steps {steps}, failures {s['failures'] or 'none'}"
    )
    return 0


def _train_offset_classifier(args: argparse.Namespace) -> int:
    """Baseline 2's eye-in-hand offset classifier on a dataset's own images."""
    import torch

    from perception.offset_classifier import OffsetClassifierConfig, train_offset_classifier

    torch.set_num_threads(args.threads)
    cfg = OffsetClassifierConfig(epochs=args.epochs, seed=args.seed)
    out = args.home / "models" / (args.name or f"{args.dataset}-offsets")
    meta = train_offset_classifier(args.home / "datasets" / args.dataset, out, cfg)
    print(json.dumps({"out": str(out), **meta}) if args.json else json.dumps(meta, indent=1))
    return 0


def _training_attention(args: argparse.Namespace) -> str | None:
    """The detector whose crops the residual trains on: for a method that reads the attention
    crop, the one named, or (``auto``) the task's newest fine-tuned attention detector;
    ``oracle``, and every method that reads no crop, train on the simulator's box (none)."""
    from policy.residual.methods import method
    from policy.residual.observation import ImageInput

    name = args.attention_detector
    if name == "oracle" or method(args.method).image is not ImageInput.ATTENTION:
        return None
    if name != "auto":
        return _model(args, name)
    from perception.workflow.detector_runs import task_detector

    found = task_detector(args.home, "attention", args.task)
    if found is None:
        raise ConfigError(
            f"no attention detector for the {args.task} in {args.home / 'models'}: train one "
            "(cm4rasse train-detector --view attention) or name one with --attention-detector; "
            "--attention-detector oracle trains on the simulator's box instead (an ablation)"
        )
    return str(found)


def _train_policy(args: argparse.Namespace) -> int:
    from policy.residual.agent import AgentConfig
    from policy.residual.training import TrainConfig, set_threads, train

    set_threads(args.threads)
    agent = AgentConfig(
        gradient_steps=args.gradient_steps,
        learning_starts=args.learning_starts,
        shared_encoder=args.shared_encoder,
    )
    cfg = TrainConfig(
        task=args.task,
        method=args.method,
        episodes=args.episodes,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        max_steps=args.max_steps,
        axes=tuple(a.strip() for a in args.axes.split(",")),
        agent=agent,
        attention_detector=_training_attention(args),
        pipelined=not args.sequential,
    )
    out = args.out or args.home / "policies" / f"{cfg.task}_{cfg.method}_s{cfg.seed}"

    def report(row: dict) -> None:
        if args.progress == "json":
            print(json.dumps(row), flush=True)
        else:
            line = f"episode {row['episode']:4d}  reward {row['reward']:9.2f}  "
            line += f"success {row['success']}  E_r {1000 * row['E_r']:.1f} mm"
            print(line, file=sys.stderr)

    result = train(cfg, Path(out), report, fresh=args.fresh)
    print(json.dumps({"out": str(out), **result}))
    return 0


def _perception_step(args: argparse.Namespace) -> int:
    """``label``, ``calibrate``, ``autolabel``: one step on HOME/datasets/NAME."""
    from perception.workflow import labelling_steps as workflow

    root = args.home / "datasets" / args.dataset
    if args.command == "label":
        if not args.simulated:
            print(
                "cm4rasse label: manual labels come from the browser labelling page; "
                "--simulated runs the simulated annotator instead",
                file=sys.stderr,
            )
            return 2
        result = workflow.label_simulated(root, args.k, args.sigma, args.seed)
    elif args.command == "calibrate" and args.refine_attention and not args.refine_global:
        print("cm4rasse calibrate: --refine-attention needs --refine-global", file=sys.stderr)
        return 2
    elif args.command == "calibrate" and args.refine_global:
        from perception.workflow.detector_runs import model_path

        attention = args.refine_attention and model_path(args.home, args.refine_attention)
        result = workflow.refine_calibration(
            root,
            model_path(args.home, args.refine_global),
            attention or None,
            progress=_progress(args.progress),
        )
    elif args.command == "calibrate":
        result = workflow.calibrate_dataset(root)
    else:
        result = workflow.autolabel_dataset(root, args.val_fraction, args.seed)
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


def _detector_step(args: argparse.Namespace) -> int:
    """``pretrain-detector``, ``train-detector``, ``eval-detector`` (detector_workflow)."""
    import torch

    from perception.dataset.directory import Dataset
    from perception.detector.train import TrainConfig
    from perception.workflow import detector_runs as dw
    from perception.workflow.pretraining_set import SyntheticConfig
    from policy.task.task_spec import load_builtin

    torch.set_num_threads(args.threads)
    if args.command == "eval-detector":
        result = dw.evaluate_on_dataset(
            args.home, args.dataset, args.model, args.split, args.calibration
        )
        print(json.dumps(result) if args.json else json.dumps(result, indent=1))
        return 0
    task = args.task if args.command == "pretrain-detector" else None
    task = task or Dataset.load(args.home / "datasets" / args.dataset).task
    s = load_builtin(TaskKind(task)).s_uncon
    s_uncon = ((s.x.lo, s.x.hi), (s.y.lo, s.y.hi), (s.rz.lo, s.rz.hi))
    train = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed)

    def report(row: dict) -> None:
        if args.progress == "json":
            print(json.dumps(row | {"progress": row["epoch"] / row["epochs"]}), flush=True)
        else:
            print(
                f"epoch {row['epoch']:3d}/{row['epochs']}  loss {row['loss']:.4f}  "
                f"{row['seconds']:.1f} s",
                file=sys.stderr,
            )

    common = dict(name=args.name, width=args.width, fresh=args.fresh, progress=report)
    if args.command == "pretrain-detector":
        synthetic = SyntheticConfig(samples=args.samples, boards=args.boards, seed=args.seed)
        bottlenecks = {t: load_builtin(t).key_poses["bottleneck"] for t in TaskKind}
        result = dw.pretrain(
            args.home,
            args.view,
            synthetic,
            train,
            s_uncon,
            bottlenecks,
            render_progress=_progress(args.progress),
            **common,
        )
    else:
        result = dw.train_on_dataset(
            args.home,
            args.dataset,
            args.view,
            train,
            s_uncon,
            args.init,
            augment_to=args.augment_to,
            **common,
        )
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from policy.experiments.reproduce import BUDGETS, reproduce

    def report(row: dict) -> None:
        if args.progress == "json":
            print(json.dumps(row), flush=True)
        else:
            print(f"stage {row['stage']}: {row['wall_s']:.0f} s", file=sys.stderr, flush=True)

    methods = tuple(args.methods.split(","))
    paths = [
        reproduce(args.task, args.home, BUDGETS[args.budget], report, methods, seed, args.seed)
        for seed in args.seeds
    ]
    out = {"report": str(paths[0])} if len(paths) == 1 else {"reports": list(map(str, paths))}
    if len(paths) > 1:
        out["spread"] = _reproduction_spread(args, paths)
    print(json.dumps(out) if args.json else "\n".join(map(str, paths)))
    return 0


def _reproduction_spread(args: argparse.Namespace, reports: list[Path]) -> str:
    """The mean and range over the pipeline seeds' reports, written beside them."""
    from policy.experiments.report import spread

    results = [json.loads((p.parent / "results.json").read_text()) for p in reports]
    seeds = "-".join(map(str, args.seeds))
    path = args.home / "reports" / f"reproduce-{args.task}-{args.budget}-seeds{seeds}.json"
    path.write_text(json.dumps(spread(results), indent=1) + "\n")
    return str(path)


def _recordings_info(args: argparse.Namespace) -> int:
    from recordings import info

    i = info(Path(args.file))
    if args.json:
        print(json.dumps({**i.__dict__, "duration": i.duration}))
        return 0
    state = {"truncated": "truncated (writer killed?)"}.get(i.state, i.state)
    print(f"{i.path}: {state}, {i.duration:.2f} s, {sum(i.counts.values())} messages")
    for topic, n in sorted(i.counts.items()):
        print(f"  {topic:28} {i.schemas.get(topic, ''):28} {n:7d}")
    for name, values in i.metadata.items():
        print(f"  metadata {name}: " + ", ".join(f"{k}={v}" for k, v in values.items()))
    return 0


def _replay(args: argparse.Namespace) -> int:
    from server.replay.replay_view import replay

    if args.host not in LOOPBACK:  # viser has no authentication; serve relays it behind a token
        print(
            f"refusing to bind {args.host}: replay serves loopback only (for other machines,"
            " `cm4rasse serve --token` relays it)",
            file=sys.stderr,
        )
        return 2
    replay(Path(args.file), args.host, args.port, args.progress)
    return 0


def _live_stack(args: argparse.Namespace):
    """The live cell's detectors and policy from the serve flags, checked before starting."""
    from server.live.protocol import LiveStack

    def under(folder: str, name: str | None) -> str | None:
        if name is None:
            return None
        return str(name if Path(name).exists() else args.home / folder / name)

    stack = LiveStack(
        detector=under("models", args.detector),
        calibration=args.calibration and str(args.calibration),
        attention_detector=under("models", args.attention_detector),
        policy=under("policies", args.policy),
    )
    stack.check()
    return stack


LOOPBACK = ("127.0.0.1", "localhost", "::1")


class TokenRefused(ValueError):
    """The serve flags give no usable token for the address, or a token where none may be."""


def _token(args: argparse.Namespace) -> tuple[str | None, bool]:
    """The dashboard's token from ``--token-file``, ``CM4RASSE_TOKEN`` or ``--token`` (in that
    order), else a random one on loopback, or none with ``--no-token`` on loopback; and
    whether it was made here (and so is shown in the URL printed)."""
    loopback = args.host in LOOPBACK
    if args.no_token:
        if not loopback:
            raise TokenRefused(
                f"refusing --no-token on {args.host}: only loopback may go " "without a token"
            )
        return None, False
    token = os.environ.get("CM4RASSE_TOKEN") or args.token
    if args.token_file:
        try:
            token = Path(args.token_file).read_text().strip()
        except (OSError, UnicodeDecodeError) as e:
            raise TokenRefused(f"cannot read --token-file: {e}") from None
        if not token:
            raise TokenRefused(f"--token-file {args.token_file} is empty")
    if token:
        return token, False
    if not loopback:
        raise TokenRefused(
            f"refusing to bind {args.host} without a token (--token-file, "
            "CM4RASSE_TOKEN or --token)"
        )
    return secrets.token_urlsafe(32), True


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app
    from server.guard import allowed_hosts
    from server.job_process import Budget
    from server.jobs import JobRunner
    from server.live.live_view import LiveView
    from server.replay.replay_host import ReplayHost

    try:
        token, made = _token(args)
        allowed_hosts(args.allow_host)
        budget = Budget.sharing(args.job_nice, args.job_cores)
    except ValueError as e:  # TokenRefused too
        print(f"cm4rasse serve: {e}", file=sys.stderr)
        return 2
    try:
        stack = _live_stack(args)
    except (ValueError, Cm4rasseError) as e:
        print(f"cm4rasse serve: {e}", file=sys.stderr)
        return 2
    record = None if args.no_record else args.home / "recordings"
    runner = JobRunner(args.home, budget=budget)
    tasks_dir = args.home / "tasks"
    # The 3D views listen on loopback only: other machines reach them through the app's
    # token-checked relay (server.viser_proxy), as viser has no authentication of its own.
    live = LiveView(
        "127.0.0.1",
        args.viser_port,
        TaskKind(args.task),
        args.speed,
        record,
        tasks_dir,
        runs_dir=args.home / "policies",
        stack=stack,
    )
    with live as view:
        replays = ReplayHost("127.0.0.1", args.replay_port)
        app = create_app(runner, token, view.server.get_port(), replays, args.allow_host)
        print(
            f"cm4rasse dashboard on {_dashboard_url(args, token if made else None)}  (3D view "
            "at /viser/live/, Ctrl-C to stop)",
            flush=True,
        )
        # SIGTERM stops like Ctrl-C: uvicorn shuts down, then re-raises the signal it caught,
        # and this handler turns it into KeyboardInterrupt so that the jobs, the live cell and
        # its recording are closed here rather than killed by the default handler.
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
        except KeyboardInterrupt:
            pass
        finally:
            runner.shutdown()
    return 0


def _dashboard_url(args: argparse.Namespace, token: str | None) -> str:
    """The URL to open: with ``?token=`` when the token is shown (one made for this run)."""
    host = f"[{args.host}]" if ":" in args.host else args.host
    return f"http://{host}:{args.port}/" + (f"?token={token}" if token else "")


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cm4rasse", description=__doc__.splitlines()[0])
    p.add_argument("--home", type=Path, default=default_home(), help="workspace directory")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("snapshot", help="PNG images from both cameras at home and bottleneck")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--task", choices=[*map(str, TaskKind), "all"], default="all")
    s.add_argument("--json", action="store_true", help="print the written paths as JSON")
    s.set_defaults(func=_snapshot)

    tasks = list(map(str, TaskKind))
    s = sub.add_parser("teach", help="teach a task by a scripted demonstration, write its spec")
    s.add_argument("--builtin", action="store_true", help="a built-in task (with --task)")
    s.add_argument("--task", choices=tasks, default=None)
    s.add_argument("--part", type=Path, default=None, help="a part file (cm4rasse.part/1)")
    s.add_argument("--out", default=None, help="spec file (default: HOME/tasks/NAME.json)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=_teach)

    s = sub.add_parser("part", help="part files (cm4rasse.part/1)")
    psub = s.add_subparsers(dest="part_command", required=True)
    c = psub.add_parser("check", help="validate a part file; its fit, or why it cannot be built")
    c.add_argument("file", type=Path)
    c.add_argument("--json", action="store_true", help="one JSON document")
    c.set_defaults(func=_part_check)

    taught = "peg, gear, or a task taught under HOME/tasks (cm4rasse teach --part)"
    s = sub.add_parser("collect", help="embodied data collection: the robot places the board")
    s.add_argument("--task", required=True, metavar="TASK", help=taught)
    s.add_argument("--points", type=int, required=True, help="board placements (m)")
    s.add_argument("--poses", type=int, required=True, help="bottleneck offsets per placement (n)")
    s.add_argument(
        "--dataset",
        default=None,
        help="name under HOME/datasets " "(default: TASK_embodied_MxN_sSEED)",
    )
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--scene",
        default="semi_structured",
        help="scene-variation file, or " "semi_structured|clean",
    )
    s.add_argument("--spec", default=None, help="task spec file (default: the built-in one)")
    s.add_argument("--no-record", action="store_true", help="do not record the session to MCAP")
    s.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the dataset of that name, or discard what a killed collection left of it",
    )
    s.add_argument("--progress", choices=["bar", "json"], default="bar")
    s.add_argument("--json", action="store_true", help="one line of JSON")
    s.set_defaults(func=_collect)

    s = sub.add_parser(
        "train-offset-classifier",
        help="baseline 2's eye-in-hand offset classifier, on a dataset's images and offsets",
    )
    s.add_argument("--dataset", required=True, help="name under HOME/datasets")
    s.add_argument("--name", default=None, help="model name (default: DATASET-offsets)")
    s.add_argument("--epochs", type=int, default=60)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--threads", type=int, default=1, help="torch threads")
    s.add_argument("--json", action="store_true", help="one line of JSON")
    s.set_defaults(func=_train_offset_classifier)

    s = sub.add_parser("evaluate", help="deployment trials in the semi-structured cell")
    s.add_argument("--task", required=True, metavar="TASK", help=taught)
    s.add_argument("--method", choices=["base", "b1", "spiral", "b2", *METHODS], default="base")
    s.add_argument(
        "--model",
        default=None,
        help="run directory of a trained residual, or b2's offset classifier (a name in "
        "HOME/models)",
    )
    s.add_argument("--cell", choices=["semi_structured", "classroom"], default="semi_structured")
    s.add_argument(
        "--pose-source",
        choices=["oracle", "detector", "taught"],
        default="oracle",
        help="the board pose: the simulator's, the global detector's, or the taught one (b2)",
    )
    s.add_argument("--detector", default=None, help="global detector (name in HOME/models)")
    s.add_argument("--calibration", type=Path, default=None, help="the cell's calibration.json")
    s.add_argument("--attention-detector", default=None, help="attention detector for the crop")
    s.add_argument(
        "--localisation",
        choices=["joint", "eq34"],
        default="joint",
        help="board pose from every box at once, or the paper's eq. 3-4",
    )
    s.add_argument("--scene", default=None, help="scene-variation file, or semi_structured|clean")
    s.add_argument("--error-mm", type=float, default=0.0, help="injected goal error (mm)")
    s.add_argument("--trials", type=int, default=100)
    s.add_argument(
        "--seed",
        type=parse_seed,
        default=0,
        help="trial i draws from (seed, i); 'report': the release's report seed, for a "
        "table's figures; 'dev': the development seed printed beside it; tune below 100000",
    )
    s.add_argument("--spec", default=None, help="task spec file (default: the built-in one)")
    s.add_argument("--workers", type=int, default=1)
    s.add_argument("--progress", choices=["bar", "json"], default="bar")
    s.add_argument("--out", type=Path, default=None, help="write the per-trial and summary JSON")
    s.add_argument(
        "--json",
        nargs="?",
        const=True,
        default=None,
        metavar="OUT",
        help="print the summary as one JSON document (--json OUT: the old spelling of --out)",
    )
    s.add_argument("--record", type=Path, default=None, metavar="DIR", help="MCAP per trial")
    s.add_argument("--record-images", action="store_true", help="also record both cameras")
    s.set_defaults(func=_evaluate)

    s = sub.add_parser("train-policy", help="train the residual policy (SAC) in the classroom")
    s.add_argument("--task", choices=tasks, required=True)
    s.add_argument("--method", choices=list(METHODS), default="ours")
    s.add_argument("--episodes", type=int, default=300)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--checkpoint-every", type=int, default=25, help="episodes per checkpoint")
    s.add_argument("--out", type=Path, default=None, help="run directory (resumed if present)")
    s.add_argument("--fresh", action="store_true", help="discard a previous run in --out")
    s.add_argument("--threads", type=int, default=1, help="torch threads")
    s.add_argument("--max-steps", type=int, default=120, help="policy steps per episode")
    s.add_argument("--gradient-steps", type=int, default=200, help="SAC updates per episode")
    s.add_argument("--learning-starts", type=int, default=600, help="random steps first")
    s.add_argument(
        "--axes", default="x,y,z", help="components of F_d the residual sets (of x,y,z,rx,ry,rz)"
    )
    s.add_argument(
        "--attention-detector",
        default="auto",
        metavar="MODEL",
        help="crop with this attention detector, as deployed; auto (default): the task's newest "
        "fine-tuned one; oracle: the simulator's box (an ablation)",
    )
    s.add_argument(
        "--sequential",
        action="store_true",
        help="run each episode's updates before the next episode, as SB3 orders "
        "them (default: beside it, on a second core)",
    )
    s.add_argument(
        "--shared-encoder",
        action="store_true",
        help="one feature extractor trained by the TD loss, read detached by the actor "
        "(DrQ's arrangement; default: the actor and the critics each their own)",
    )
    s.add_argument("--progress", choices=["bar", "json"], default="bar")
    s.set_defaults(func=_train_policy)

    for name, what in (
        ("label", "label the images chosen for a person (--simulated: simulated annotator)"),
        ("calibrate", "fit cTr, rTc and J (eq. 10-12) from the manual labels; Table I STDs"),
        ("autolabel", "label every image from the calibration; export YOLO and COCO"),
    ):
        s = sub.add_parser(name, help=what)
        s.add_argument("--dataset", required=True, help="name under HOME/datasets")
        s.add_argument("--json", action="store_true", help="one line of JSON")
        s.set_defaults(func=_perception_step)
        if name == "label":
            s.add_argument("--simulated", action="store_true", help="the simulated annotator")
            s.add_argument("--k", type=int, default=8, help="images per camera")
            s.add_argument("--sigma", type=float, default=2.0, help="click noise (px)")
        if name != "calibrate":
            s.add_argument("--seed", type=int, default=0)
        else:
            s.add_argument(
                "--refine-global",
                default=None,
                metavar="MODEL",
                help="refit cTr, rTc and the features on this global detector's "
                "boxes over every image, after a first fit: the pre-trained one before "
                "autolabel (self-calibration), the fine-tuned one after; a refit that "
                "disagrees with the clicks is not used",
            )
            s.add_argument(
                "--refine-attention",
                default=None,
                metavar="MODEL",
                help="with --refine-global: refit J on this attention detector's " "ROI boxes",
            )
            s.add_argument(
                "--progress",
                choices=["bar", "json"],
                default="bar",
                help="of a refit, image by image",
            )
        if name == "autolabel":
            s.add_argument("--val-fraction", type=float, default=0.2)

    views = ["global", "attention"]
    for name, what in (
        ("pretrain-detector", "pre-train a detector on a rendered, procedurally varied set"),
        ("train-detector", "fine-tune (--init) or train a detector on a dataset's auto-labels"),
        ("eval-detector", "P, R, mAP@.5, mAP@.5:.95 (pycocotools) and localisation error"),
    ):
        s = sub.add_parser(name, help=what)
        s.add_argument("--json", action="store_true", help="one line of JSON")
        s.add_argument("--threads", type=int, default=1, help="torch threads")
        s.set_defaults(func=_detector_step)
        if name == "eval-detector":
            s.add_argument("--dataset", required=True, help="name under HOME/datasets")
            s.add_argument("--model", required=True, help="name under HOME/models, or a path")
            s.add_argument("--split", choices=["train", "val"], default="val")
            s.add_argument(
                "--calibration",
                default=None,
                help="calibration.json for eq. 3-4 " "(default: the dataset's)",
            )
            continue
        s.add_argument("--view", choices=views, required=True)
        s.add_argument("--epochs", type=int, default=30 if name == "pretrain-detector" else 60)
        s.add_argument("--batch-size", type=int, default=8)
        s.add_argument("--lr", type=float, default=2e-3)
        s.add_argument("--seed", type=int, default=0)
        s.add_argument("--width", type=int, default=16, help="channels at stride 4")
        s.add_argument("--name", default=None, help="run name under HOME/models")
        s.add_argument("--fresh", action="store_true", help="discard a previous run of the name")
        s.add_argument("--progress", choices=["bar", "json"], default="bar")
        if name == "pretrain-detector":
            s.add_argument("--task", choices=tasks, default="peg", help="its S_uncon")
            s.add_argument("--samples", type=int, default=2000, help="rendered samples")
            s.add_argument("--boards", type=int, default=6, help="board variants")
        else:
            s.add_argument("--dataset", required=True, help="name under HOME/datasets")
            s.add_argument("--init", default=None, help="pre-trained model (name or path)")
            s.add_argument(
                "--augment-to",
                type=int,
                default=None,
                metavar="N",
                help="images per epoch: the training split repeated, each draw " "augmented afresh",
            )

    s = sub.add_parser("reproduce", help="the whole pipeline from nothing, and its report")
    s.add_argument("--task", choices=tasks, required=True)
    g = s.add_mutually_exclusive_group()
    g.add_argument(
        "--quick",
        dest="budget",
        action="store_const",
        const="quick",
        default="full",  # the first of a dest's actions gives its default
        help="tiny budget: plumbing, not quality (the same as --budget quick)",
    )
    g.add_argument(
        "--budget",
        choices=["quick", "hour", "full"],
        default="full",
        help="hour: sized to deploy a policy within an hour on a 2-core CPU; "
        "full: the paper's scale",
    )
    s.add_argument(
        "--methods",
        default="base,b1,spiral,b2,ours",
        help="comma-separated methods to evaluate (of base, b1, spiral, b2, ours); the "
        "residual and b2's classifier are trained whichever are named",
    )
    s.add_argument(
        "--seeds",
        type=_seed_list,
        default=[0],
        help="comma-separated pipeline seeds (collection, annotator, pre-training, training), "
        "one run each, and their mean and range",
    )
    s.add_argument(
        "--seed",
        type=parse_seed,
        default=REPORT_SEED,
        help="the evaluation's trials: 'report' (the release's report seed, the default), "
        "'dev' or an integer (development: below 100000)",
    )
    s.add_argument("--progress", choices=["bar", "json"], default="bar")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=_reproduce)

    s = sub.add_parser("recordings", help="inspect MCAP recordings")
    rsub = s.add_subparsers(dest="recordings_command", required=True)
    r = rsub.add_parser("info", help="channels, counts, duration, outcome of a recording")
    r.add_argument("file")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=_recordings_info)

    s = sub.add_parser("replay", help="replay a recording in the 3D view")
    s.add_argument("file")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8080)
    s.add_argument(
        "--progress",
        choices=["bar", "json"],
        default="bar",
        help="json: print the state as JSON lines, stop when stdin closes",
    )
    s.set_defaults(func=_replay)

    s = sub.add_parser("serve", help="the dashboard: REST API, pages, live 3D view (viser)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000, help="the dashboard and its API")
    s.add_argument("--viser-port", type=int, default=8080, help="live 3D view (loopback)")
    s.add_argument("--replay-port", type=int, default=8081, help="replay 3D view (loopback)")
    s.add_argument(
        "--token-file",
        default=None,
        metavar="PATH",
        help="the token every request for data needs, from this file (preferred; "
        "or the environment's CM4RASSE_TOKEN); required off loopback, where a "
        "random one is made per run and printed in the URL to open",
    )
    s.add_argument(
        "--token",
        default=None,
        help="the token on the command line (visible in ps and shell history: "
        "prefer --token-file or CM4RASSE_TOKEN)",
    )
    s.add_argument(
        "--no-token",
        action="store_true",
        help="no token on loopback (refused on any other address)",
    )
    s.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME[:PORT]",
        help="a host name the dashboard answers to besides loopback and the address "
        "it is reached at (a name in DNS or behind a proxy); repeatable",
    )
    s.add_argument("--task", choices=list(map(str, TaskKind)), default=str(TaskKind.PEG))
    s.add_argument("--speed", type=float, default=1.0, help="simulation speed (× real time)")
    s.add_argument("--no-record", action="store_true", help="do not record the session to MCAP")
    s.add_argument(
        "--job-nice",
        type=int,
        default=JOB_NICE,
        help="niceness added to the dashboard's jobs, so that the live view keeps its rate",
    )
    s.add_argument(
        "--job-cores",
        type=int,
        default=None,
        metavar="N",
        help="CPUs the dashboard's jobs are held to (default: all but one)",
    )
    s.add_argument(
        "--detector",
        default=None,
        metavar="MODEL",
        help="global detector (name under HOME/models, or a path): live trials "
        "localise the board with it, the eye-to-hand panel shows its boxes",
    )
    s.add_argument(
        "--calibration",
        default=None,
        metavar="FILE",
        help="the cell's calibration.json, with --detector",
    )
    s.add_argument(
        "--attention-detector",
        default=None,
        metavar="MODEL",
        help="attention detector: the eye-in-hand box and the policy's crop",
    )
    s.add_argument(
        "--policy",
        default=None,
        metavar="RUN",
        help="trained residual (name under HOME/policies, or a path) for live trials",
    )
    s.set_defaults(func=_serve)
    _home_on_every_command(sub, rsub)
    return p


def _home_on_every_command(*groups) -> None:
    """``--home`` also after the command (``cm4rasse serve --home DIR``), where it wins over
    one given before it."""
    for parser in (p for group in groups for p in group.choices.values()):
        parser.add_argument(
            "--home",
            type=Path,
            default=argparse.SUPPRESS,
            help="workspace directory (as before the command)",
        )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (Cm4rasseError, RecordingError) as e:
        print(f"cm4rasse {args.command}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
