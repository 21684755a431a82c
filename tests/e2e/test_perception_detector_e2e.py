"""The detectors end to end on rendered images, small: a tiny pre-training set rendered and
trained on, fine-tuning on a staged task dataset's auto-labels until it overfits them, COCO
evaluation by pycocotools, and DetectorPose / DetectorAttention in the cell; a killed run
resumes, a changed one is refused."""

from __future__ import annotations

import json
import queue
import shutil
import threading

import numpy as np
import pytest
import torch
from conftest import next_frame

from perception.boxes import box_iou
from perception.calibration.calibration_file import CALIBRATION, Calibration
from perception.calibration.fits import wrap_angle
from perception.dataset.collection_plan import plan_collection, write_staged_dataset
from perception.detector.data import Augment
from perception.detector.model import Detector
from perception.detector.train import CHECKPOINT, RUN, TrainConfig
from perception.errors import DetectorError
from perception.localisation import DetectorAttention, DetectorPose
from perception.workflow import labelling_steps as workflow
from perception.workflow.detector_runs import evaluate_on_dataset, pretrain, train_on_dataset
from perception.workflow.pretraining_set import SyntheticConfig
from policy.residual.agent import AgentConfig, PolicyCard, SacResidual
from policy.residual.curriculum import ErrorCurriculum
from policy.residual.observation import OracleAttention
from policy.residual.training import TrainConfig as PolicyTrainConfig
from policy.residual.training import train, training_env
from policy.task.task_spec import load_builtin
from server.cli import main
from server.live.protocol import LiveStack, command
from server.live.sim_loop import PANEL_SIZE, SimLoop
from workcell.errors import ConfigError
from workcell.scene import EYE_IN_HAND, EYE_TO_HAND, BoardMode, SceneConfig
from workcell.task_geometry import TaskKind
from workcell.workcell import Workcell, WorkcellConfig

pytestmark = pytest.mark.slow
SPEC = load_builtin(TaskKind.PEG)
S = SPEC.s_uncon
S_UNCON = ((S.x.lo, S.x.hi), (S.y.lo, S.y.hi), (S.rz.lo, S.rz.hi))
#: Placements of the task dataset: the middle of the workspace, so that few images suffice.
NEAR_CENTRE = ((0.47, 0.53), (-0.03, 0.03), (-0.3, 0.3))
STILL = Augment(
    shift=0.0, flip=False, brightness=0.0, contrast=0.0, colour=0.0, noise=0.0, exposure=(1.0, 1.0)
)


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    """A workspace with a pre-trained detector pair and a calibrated, auto-labelled dataset."""
    torch.set_num_threads(1)
    home = tmp_path_factory.mktemp("home")
    bottlenecks = {t: load_builtin(t).key_poses["bottleneck"] for t in TaskKind}
    tiny = SyntheticConfig(samples=4, boards=2)
    for view in ("global", "attention"):
        pretrain(
            home, view, tiny, TrainConfig(epochs=1, batch_size=2), S_UNCON, bottlenecks, width=8
        )
    root = home / "datasets" / "task"
    with Workcell(WorkcellConfig(scene=SceneConfig(board_mode=BoardMode.FREE))) as cell:
        plan = plan_collection(NEAR_CENTRE, 6, 1, seed=0)
        write_staged_dataset(root, cell, plan, SPEC.key_poses["bottleneck"])
    workflow.label_simulated(root, k=6, sigma_px=0.5)
    workflow.calibrate_dataset(root)
    workflow.autolabel_dataset(root, val_fraction=0.0)
    for view, epochs in (("global", 60), ("attention", 40)):
        train = TrainConfig(epochs=epochs, batch_size=2, lr=5e-3, warmup=0.02, augment=STILL)
        train_on_dataset(home, "task", view, train, S_UNCON, init=f"pretrained-{view}")
    return home


def test_fine_tuned_detectors_overfit_their_images(home) -> None:
    for view in ("global", "attention"):
        figures = evaluate_on_dataset(home, "task", f"task-{view}", split="train")
        assert figures["images"] == 6
        assert figures["recall"] == 1.0 and figures["mAP50"] > 0.9, (view, figures)
        if view == "global":
            loc = figures["localisation"]
            assert loc["not_found"] == 0 and loc["max_mm"] < 5.0 and loc["max_deg"] < 3.0, loc


def test_detector_pose_and_attention_in_the_cell(home) -> None:
    cal = Calibration.load(home / "datasets" / "task" / CALIBRATION)
    pose = DetectorPose(Detector.load(home / "models" / "task-global"), cal.eye_to_hand)
    attention = DetectorAttention(Detector.load(home / "models" / "task-attention"))
    plan = plan_collection(NEAR_CENTRE, 6, 1, seed=0)
    with Workcell(WorkcellConfig(scene=SceneConfig(board_mode=BoardMode.FREE))) as cell:
        x, y, rz = plan.placements[2]
        cell.reset((x, y, rz))
        X_O = pose.estimate(cell, SPEC)
        assert X_O is not None
        truth = cell.board_pose().to_xyzrpy()
        got = X_O.to_xyzrpy()
        assert np.hypot(*(got[:2] - truth[:2])) < 0.01
        assert abs(np.degrees(wrap_angle(got[5] - truth[5]))) < 5.0
        assert got[2] == pytest.approx(SPEC.board_pose(x, y, rz).p[2])
        board = SPEC.board_pose(x, y, rz)
        cell.teleport_tcp(board @ SPEC.key_poses["bottleneck"])
        image = cell.render(EYE_IN_HAND)
        got_box, want = attention.roi(cell, image), OracleAttention().roi(cell, image)
        iou = box_iou(torch.tensor([got_box], dtype=float), torch.tensor([want], dtype=float))
        assert float(iou[0, 0]) > 0.7, (got_box, want)
    with pytest.raises(DetectorError, match="global detector"):
        DetectorPose(attention.detector, cal.eye_to_hand)


def test_a_killed_run_resumes_and_a_changed_one_is_refused(home) -> None:
    run = home / "models" / "resume"
    train = TrainConfig(epochs=2, batch_size=3, augment=STILL)
    first = train_on_dataset(home, "task", "attention", train, S_UNCON, name="resume")
    assert first["resumed_at_epoch"] == 0
    # as if killed after epoch 1: the checkpoint of epoch 1, the run not done
    state = torch.load(run / CHECKPOINT, weights_only=True)
    state["epoch"] = 1
    torch.save(state, run / CHECKPOINT)
    (run / RUN).write_text((run / RUN).read_text().replace('"done"', '"running"'))
    (run / "model.pt").unlink()
    again = train_on_dataset(home, "task", "attention", train, S_UNCON, name="resume")
    assert again["resumed_at_epoch"] == 1 and (run / "model.pt").exists()
    assert train_on_dataset(home, "task", "attention", train, S_UNCON, name="resume") == again
    with pytest.raises(DetectorError, match="other configs"):
        other = TrainConfig(epochs=3, batch_size=3, augment=STILL)
        train_on_dataset(home, "task", "attention", other, S_UNCON, name="resume")
    relabelled = home / "datasets" / "relabelled"
    shutil.copytree(home / "datasets" / "task", relabelled)
    train_on_dataset(home, "relabelled", "attention", train, S_UNCON, name="relabel")
    coco = relabelled / "export" / "attention" / "coco" / "train.json"
    doc = json.loads(coco.read_text())
    doc["annotations"][0]["bbox"][0] += 1.0  # e.g. auto-labelled again from a refined fit
    coco.write_text(json.dumps(doc))
    with pytest.raises(DetectorError, match="other configs or data"):
        train_on_dataset(home, "relabelled", "attention", train, S_UNCON, name="relabel")
    (run / CHECKPOINT).write_bytes(b"\0" * 10)
    (run / RUN).write_text((run / RUN).read_text().replace('"done"', '"running"'))
    with pytest.raises(DetectorError, match="not a readable detector checkpoint"):
        train_on_dataset(home, "task", "attention", train, S_UNCON, name="resume")


def test_evaluation_with_the_detector_pose_records_what_it_saw(home, tmp_path) -> None:
    from conftest import validate_mcap

    from policy.experiments.evaluation import EvalConfig, evaluate

    cfg = EvalConfig(
        task="peg",
        pose_source="detector",
        trials=1,
        seed=2,
        detector=str(home / "models" / "task-global"),
        calibration=str(home / "datasets" / "task" / CALIBRATION),
        record_dir=str(tmp_path),
    )
    trial = evaluate(cfg)["trials"][0]
    assert trial["outcome"] in {"success", "timeout", "out_of_workspace", "excessive_force"}
    (path,) = tmp_path.glob("*.mcap")
    counts = validate_mcap(path)
    assert counts["/camera/eye_to_hand"] == counts["/camera/eye_to_hand/detections"] == 1


def test_refined_calibration_localises_from_the_detectors_boxes(home, capsys) -> None:
    shutil.copytree(home / "datasets" / "task", home / "datasets" / "refined")
    argv = [
        "--home",
        str(home),
        "dataset",
        "calibrate",
        "--dataset",
        "refined",
        "--json",
        "--refine-global",
        "task-global",
        "--refine-attention",
        "task-attention",
    ]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    refined = Calibration.load(home / "datasets" / "refined" / CALIBRATION)
    assert refined.refined_with == result["refined_with"]
    assert refined.refined_with["images"] == 6 and "roi" in refined.refined_with["rejected"]
    assert refined.labelled == Calibration.load(home / "datasets" / "task" / CALIBRATION).labelled
    assert result["std"]["all"]["rTc_mm"] < 5.0 and result["std"]["all"]["J_px"] < 5.0
    figures = evaluate_on_dataset(
        home,
        "task",
        "task-global",
        split="train",
        calibration=home / "datasets" / "refined" / CALIBRATION,
    )
    loc = figures["localisation"]
    assert loc["not_found"] == 0 and loc["max_mm"] < 5.0, loc
    before = (home / "datasets" / "refined" / CALIBRATION).read_bytes()
    assert main([*argv[:-4], "--refine-global", "no-such-model"]) != 0
    assert "no such detector model" in capsys.readouterr().err
    assert (home / "datasets" / "refined" / CALIBRATION).read_bytes() == before  # untouched


def test_live_cell_localises_with_the_detector_and_shows_its_boxes(home, tmp_path) -> None:
    stack = LiveStack(
        detector=str(home / "models" / "task-global"),
        calibration=str(home / "datasets" / "task" / CALIBRATION),
        attention_detector=str(home / "models" / "task-attention"),
    )
    stack.check()
    commands, frames = queue.Queue(), queue.Queue()
    loop = SimLoop(commands, frames, "peg", speed=8.0, stack=stack)
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()

    try:
        x, y, rz = plan_collection(NEAR_CENTRE, 6, 1, seed=0).placements[2]
        commands.put(command("place", pose=[x, y, rz]))
        placed = lambda f: f.images and abs(f.board[0] - x) < 1e-3 and len(f.detections) == 3  # noqa: E731
        f = next_frame(frames, placed, 120.0)
        assert f.stack == "base policy, detector pose"
        scale = PANEL_SIZE[0] / loop.cell.camera(EYE_TO_HAND).width
        truth = scale * loop.cell.camera(EYE_TO_HAND).project(loop.cell.board_pose().p[None])[0]
        u0, v0, u1, v1 = f.detections["board"][1]
        assert np.hypot((u0 + u1) / 2 - truth[0], (v0 + v1) / 2 - truth[1]) < 6.0  # panel px
        assert f.images[EYE_TO_HAND].shape[:2] == (PANEL_SIZE[1], PANEL_SIZE[0])
        commands.put(command("trial"))
        f = next_frame(frames, lambda f: f.board_estimate is not None, 120.0)
        assert np.hypot(f.board_estimate[0] - x, f.board_estimate[1] - y) < 0.01
    finally:
        commands.put(command("stop"))
        thread.join(timeout=60)
    with pytest.raises(ValueError, match="--policy"):
        LiveStack(policy=str(tmp_path)).check()
    (tmp_path / "model.pt").write_bytes(b"not a model")
    broken = SimLoop(
        queue.Queue(),
        queue.Queue(),
        "peg",
        1.0,
        stack=LiveStack(detector=str(tmp_path), calibration=stack.calibration),
    )
    assert broken.message.startswith("error: live stack") and broken.perception.pose is None
    broken.cell.close()


def test_residual_trains_on_the_attention_detectors_crops(home, tmp_path) -> None:
    model = str(home / "models" / "task-attention")
    tiny = AgentConfig(gradient_steps=1, learning_starts=2, batch_size=2)
    cfg = PolicyTrainConfig("peg", episodes=1, max_steps=2, agent=tiny, attention_detector=model)
    env = training_env(cfg, ErrorCurriculum(cfg.curriculum))
    assert isinstance(env.envs[0].unwrapped.observer.attention, DetectorAttention)
    env.close()
    train(cfg, tmp_path)
    assert PolicyCard.load(tmp_path).attention_detector == model
    # Deployed without an attention source, it crops with the detector it was trained on…
    assert isinstance(SacResidual(tmp_path).observer.attention, DetectorAttention)
    moved = shutil.copytree(model, tmp_path / "moved")
    shutil.rmtree(model)
    try:  # …and says so when that detector is gone.
        with pytest.raises(ConfigError, match="was trained on the crops of"):
            SacResidual(tmp_path)
    finally:
        shutil.copytree(moved, model)
    with pytest.raises(ConfigError, match="no attention crop"):
        PolicyTrainConfig(task="peg", method="b4", attention_detector=model)


def test_augment_to_trains_on_that_many_draws_of_the_few_images(home) -> None:
    train = TrainConfig(epochs=1, batch_size=4)
    got = train_on_dataset(home, "task", "attention", train, S_UNCON, name="aug", augment_to=15)
    assert got["images"] == 15  # the 6 training images, drawn 15 times an epoch
    assert json.loads((home / "models" / "aug" / RUN).read_text())["data"]["augmented_to"] == 15
    with pytest.raises(DetectorError, match="< the 6 training images"):
        train_on_dataset(home, "task", "attention", train, S_UNCON, name="aug2", augment_to=3)
