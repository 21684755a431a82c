"""The dashboard in a real browser (Debian's Chromium driven by Playwright): the 3D view
connects through the dashboard's relay, and with a token only from a page that has it; a job
started from the page reaches 100 % and shows its result; a long job is cancelled from the page;
a recorded trial is listed, replayed, played and scrubbed to the middle. Screenshots go to
$CM4RASSE_SCREENSHOTS (default: the test's tmp dir)."""

from __future__ import annotations

import json
import os
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import viser
from conftest import free_port, harness, record_one_trial

from recordings import iter_messages
from server.app import create_app, serving
from server.jobs import JobRunner
from server.live.live_view import LiveView

pytestmark = pytest.mark.slow

#: the viser page in headless Chromium (software WebGL) shows its first GUI a few seconds
#: after "Connected", close to 10 s with both cores busy (CI failed at 10 s): wait up to 30 s.
VIEW_MS = 30000


@pytest.fixture(scope="module")
def home(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("home")


@pytest.fixture(scope="module")
def dashboard(home):
    if not Path(harness.CHROMIUM).exists():
        pytest.fail("Debian's chromium is missing: `make test` installs it (apt-get)")
    runner = JobRunner(home)
    # The live cell at a quarter of real time: its physics would take a core's share from
    # the page's software WebGL and the jobs for the whole module (no test runs a live trial).
    with LiveView(port=free_port(), record_dir=None, speed=0.25) as view:
        with serving(create_app(runner, viser_port=view.server.get_port())) as url:
            yield url, view
    runner.shutdown()


@pytest.fixture(scope="module")
def page():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = harness.launch_chromium(p)
        yield browser.new_page(viewport={"width": 1280, "height": 800})
        browser.close()


def shots(tmp_path: Path) -> Path:
    d = Path(os.environ.get("CM4RASSE_SCREENSHOTS", tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


def test_3d_view_connects_through_the_dashboard_relay(dashboard, page, tmp_path) -> None:
    url, view = dashboard
    page.goto(url)
    page.click("text=3D view of the live workcell")  # /viser/live/, relayed from loopback
    page.get_by_text("Connected").wait_for(timeout=VIEW_MS)
    page.get_by_text("cm4rasse workcell").wait_for(timeout=VIEW_MS)
    page.screenshot(path=shots(tmp_path) / "viser_live_view.png")


def test_with_a_token_the_3d_view_opens_only_from_a_page_that_has_it(page, tmp_path) -> None:
    live = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    live.gui.add_markdown("a token-guarded view")
    runner = JobRunner(tmp_path)
    try:
        with serving(create_app(runner, token="s3cret", viser_port=live.get_port())) as url:
            assert page.goto(f"{url}/viser/live/").status == 401
            page.goto(f"{url}/?token=s3cret")  # once: the tab keeps it
            page.click("text=3D view of the live workcell")
            page.get_by_text("Connected").wait_for(timeout=VIEW_MS)
            page.get_by_text("a token-guarded view").wait_for(timeout=VIEW_MS)
            page.screenshot(path=shots(tmp_path) / "viser_with_token.png")
    finally:
        live.stop()
        runner.shutdown()


def start_evaluation(page, url: str, trials: int):
    """Start an evaluation from the page's form; the newest job's table row."""
    page.goto(url)
    page.fill("input[name=trials]", str(trials))
    page.click("text=Start")
    return page.locator("#jobs tr").first


def test_job_from_the_page_reaches_100_percent(dashboard, page, tmp_path) -> None:
    row = start_evaluation(page, dashboard[0], trials=1)
    row.locator("text=succeeded").wait_for(timeout=120000)
    assert "100 %" in row.inner_text() and "success 1.000, 1 trials" in row.inner_text()
    page.screenshot(path=shots(tmp_path) / "dashboard_job_done.png")


def test_cancel_from_the_page(dashboard, page, tmp_path) -> None:
    row = start_evaluation(page, dashboard[0], trials=500)
    # Mid-way: once the new job (the newest row, running) has done trials and its bar moved.
    page.wait_for_function(
        "() => { const r = document.querySelector('#jobs tr'); return !!r"
        " && !!r.querySelector('.state-running') && r.querySelector('progress').value > 0; }",
        timeout=120000,
    )
    row.locator("text=Cancel").click(timeout=30000)
    row.locator("text=cancelled").wait_for(timeout=30000)
    assert 0 < float(row.locator("progress").get_attribute("value")) < 1
    page.screenshot(path=shots(tmp_path) / "dashboard_cancelled.png")


CLICK_MS = 120000  # see the replay test


def _replay_state(url: str) -> dict:
    with urllib.request.urlopen(f"{url}/api/replay", timeout=10) as r:
        return json.load(r)


def _wait_for_replay(page, condition: str, arg=None, timeout: float = CLICK_MS) -> None:
    """Wait until the page's replay state (``d``: t, duration, playing) satisfies ``condition``."""
    page.wait_for_function(
        f"(arg) => {{ const d = document.querySelector('#replay-state').dataset; "
        f"return d.t !== undefined && ({condition}); }}",
        arg=arg,
        timeout=timeout,
    )


def _slider(frame, label: str):
    """A viser slider by its label (the label's ``for`` names the slider)."""
    return frame.locator(f"[id='{frame.locator('label', has_text=label).get_attribute('for')}']")


@pytest.fixture
def small_replay_page(page):
    """A page of the same browser whose replay view is 480 × 360 px on every load: software
    WebGL draws the arm's meshes at a frame or two per second at the page's full size, and a
    click waits for a frame (the test is of the replay, not of the picture)."""
    small = page.context.browser.new_page(viewport={"width": 1280, "height": 800})
    small.add_init_script(
        "document.addEventListener('DOMContentLoaded', () => { const s ="
        " document.createElement('style'); s.textContent ="
        " '#replay-view { width: 480px; height: 360px; }'; document.head.append(s); });"
    )
    yield small
    small.close()


def test_replay_a_recorded_trial_from_the_page_and_scrub_to_the_middle(
    dashboard, small_replay_page, home, tmp_path
) -> None:
    page = small_replay_page
    path = record_one_trial(home / "recordings" / "eval", images=True)
    url = dashboard[0]
    page.goto(url)
    row = page.locator("#recordings tr", has_text=path.relative_to(home).as_posix())
    row.locator("text=complete").wait_for(timeout=30000)
    assert all(w in row.inner_text() for w in ("evaluate", "peg", "base", "success"))
    row.get_by_role("button", name="Replay").click()
    view = page.frame_locator("#replay-view")
    view.get_by_text(f"Replay: {path.name}").wait_for(timeout=60000)
    start = _replay_state(url)
    assert start["t"] == 0.0 and not start["playing"] and start["duration"] > 5.0

    # Software WebGL on two shared cores draws a frame or two per second, so a click can take
    # seconds: play slowly, so that the pause lands before the end would pause it anyway.
    _slider(view, "Speed").locator("xpath=following-sibling::div[1]//input").fill("0.2")
    _wait_for_replay(page, "d.speed === '0.2'")
    play = view.get_by_role("button", name="Play / pause")
    play.click(timeout=CLICK_MS)
    _wait_for_replay(page, "d.playing === 'true' && +d.t > 0.1")
    play.click(timeout=CLICK_MS)
    _wait_for_replay(page, "d.playing === 'false'")
    duration = start["duration"]
    assert 0.1 < _replay_state(url)["t"] < duration

    timeline = _slider(view, "Time (s)")
    box = timeline.bounding_box()
    timeline.click(position={"x": box["width"] / 2, "y": box["height"] / 2}, timeout=CLICK_MS)
    _wait_for_replay(page, "Math.abs(+d.t - arg / 2) < 0.03 * arg", arg=duration)
    middle = _replay_state(url)
    assert abs(middle["t"] - duration / 2) < 0.03 * duration and not middle["playing"]
    # The scene moved: the arm is elsewhere than at the start, exactly where the file says.
    assert np.linalg.norm(np.subtract(middle["tcp"], start["tcp"])) > 0.02
    t0 = next(iter_messages(path, {"/state"})).time
    # The state's t is rounded to 1 µs: the /tf of the drawn instant is the last within 1 µs of it.
    tf = [e for e in iter_messages(path, {"/tf"}) if e.time <= t0 + middle["t"] + 1e-6][-1]
    (tcp,) = [x["translation"] for x in tf.message["transforms"] if x["child_frame_id"] == "tcp"]
    np.testing.assert_allclose(middle["tcp"], [tcp["x"], tcp["y"], tcp["z"]], atol=2e-5)
    page.locator("#replay").scroll_into_view_if_needed()
    page.screenshot(path=shots(tmp_path) / "dashboard_replay.png", full_page=True)

    # The address names the recording and the moment; that link opens both again.
    link = page.url
    assert f"replay={path.relative_to(home).as_posix().replace('/', '%2F')}" in link, link
    assert f"t={middle['t']:.2f}" in link, link
    quarter = round(duration / 4, 2)
    page.goto(link.replace(f"t={middle['t']:.2f}", f"t={quarter}"))
    _wait_for_replay(page, "Math.abs(+d.t - arg) < 0.1", arg=quarter, timeout=60000)
    assert abs(_replay_state(url)["t"] - quarter) < 0.1


# ---------------------------------------------------------------------- labelling
def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.load(r)


def _ready(page, image_id: str) -> None:
    """Wait until the labelling canvas shows ``image_id``."""
    page.locator(f"#canvas[data-ready='1'][data-image='{image_id}']").wait_for(timeout=30000)


def _saved(page) -> None:
    page.locator("#save-state[data-state='saved']").wait_for(timeout=30000)


def _at(page, uv) -> tuple[float, float]:
    p = page.evaluate("([u, v]) => labeller.toClient(u, v)", list(uv))
    return p["x"], p["y"]


def _label_like_a_person(page, marks: dict) -> None:
    """Click the named points where they are (press O for a hidden one), or drag the ROI."""
    if "roi" in marks:
        roi = marks["roi"]
        page.mouse.move(*_at(page, roi["top_left"]))
        page.mouse.down()
        page.mouse.move(*_at(page, roi["bottom_right"]), steps=5)
        page.mouse.up()
        return
    for i, name in enumerate(("board_origin", "feature_1", "feature_2")):
        page.keyboard.press(str(i + 1))
        if "uv" in marks["points"][name]:
            page.mouse.click(*_at(page, marks["points"][name]["uv"]))
        else:
            page.keyboard.press("o")


def test_label_the_requested_images_by_clicking_then_calibrate_and_review(
    dashboard, page, home, staged_dataset, tmp_path
) -> None:
    from conftest import true_marks

    from perception.dataset.label_set import LabelSet

    url, root = dashboard[0], staged_dataset(home, "clicked")
    images = _get(f"{url}/api/datasets/clicked/to-label?k=4")["images"]
    page.set_viewport_size({"width": 1280, "height": 800})
    page.goto(f"{url}/label.html?dataset=clicked&k=4")
    for i, image in enumerate(images):
        _ready(page, image["id"])
        assert page.locator("#progress").inner_text() == f"{i + 1} of 8"
        marks = true_marks(root, image["id"])
        if i == 1:  # zoom in around the board and pan a little, as a person would
            page.mouse.move(*_at(page, marks["points"]["board_origin"]["uv"]))
            page.mouse.wheel(0, -300)
            page.locator("#canvas:not([data-scale^='1.'])").wait_for()
            page.mouse.down(button="right")
            page.mouse.move(*np.add(_at(page, marks["points"]["board_origin"]["uv"]), 40), steps=3)
            page.mouse.up(button="right")
        _label_like_a_person(page, marks)
        if i == 1:
            page.screenshot(path=shots(tmp_path) / "label_zoomed.png")
        _saved(page)
        if i == 0:  # undo and redo the last click
            page.keyboard.press("Control+z")
            page.locator("#marks li.missing").wait_for()
            page.keyboard.press("Control+y")
            _saved(page)
            page.screenshot(path=shots(tmp_path) / "label_eye_to_hand.png")
        if i == 4:
            page.screenshot(path=shots(tmp_path) / "label_eye_in_hand.png")
        if i == 5:  # a reload (a closed tab, a restarted server) keeps every label
            page.reload()
            _ready(page, image["id"])
            assert page.locator("#done").inner_text() == "6 of 8 labelled"
            assert "not drawn" not in page.locator("#marks").inner_text()
        page.keyboard.press("n")
    page.locator("#done", has_text="8 of 8 labelled").wait_for()
    labels = LabelSet.load(root / "labels/manual.json")
    assert labels.annotator == "human" and set(labels.images) == {i["id"] for i in images}
    for image in images:  # within a pixel of where the targets are
        truth, label = true_marks(root, image["id"]), labels.images[image["id"]]
        if image["camera"] == "eye_in_hand":
            want = truth["roi"]["top_left"] + truth["roi"]["bottom_right"]
            assert np.allclose(label.roi, want, atol=1.0), image["id"]
        for name, mark in truth.get("points", {}).items():
            got = label.points[name]
            assert got is None if "occluded" in mark else np.allclose(got, mark["uv"], atol=1.0)

    page.get_by_role("button", name="Calibrate").click()
    page.locator("#std tr[data-row='cTr_px']").wait_for(timeout=30000)
    manual_px, all_px = (
        float(c) for c in page.locator("#std tr[data-row='cTr_px'] td").all_inner_texts()[1:]
    )
    assert manual_px < 1.0 and all_px < 3.0
    assert page.locator("#grid figure").count() == 24
    page.screenshot(path=shots(tmp_path) / "label_calibrated.png", full_page=True)

    rejected = page.locator("figure[data-id='eye_to_hand/000002.png']")
    rejected.get_by_role("button", name="Reject").click()
    rejected.locator(".badge.rejected").wait_for()
    page.locator("figure[data-id='eye_in_hand/000003.png']").get_by_role(
        "button", name="Correct"
    ).click()
    _ready(page, "eye_in_hand/000003.png")
    roi = true_marks(root, "eye_in_hand/000003.png")["roi"]
    page.mouse.move(*_at(page, roi["bottom_right"]))
    page.mouse.down()
    page.mouse.move(*_at(page, np.add(roi["bottom_right"], 12)), steps=4)
    page.mouse.up()
    _saved(page)
    page.screenshot(path=shots(tmp_path) / "label_correcting.png")
    page.get_by_role("button", name="Back to review").click()
    page.locator("figure[data-id='eye_in_hand/000003.png'] .badge.corrected").wait_for()
    page.get_by_role("button", name="Export datasets").click()
    page.locator("#export-state[data-state='succeeded']").wait_for(timeout=120000)
    assert "1 rejected, 1 corrected" in page.locator("#export-state").inner_text()
    page.locator("#calibration").scroll_into_view_if_needed()
    page.screenshot(path=shots(tmp_path) / "label_review_exported.png", full_page=True)
    coco = json.loads((root / "export/global/coco/train.json").read_text())
    coco_val = json.loads((root / "export/global/coco/val.json").read_text())
    exported = {i["file_name"] for i in coco["images"] + coco_val["images"]}
    assert len(exported) == 11 and "eye_to_hand/000002.png" not in exported
    page.reload()  # the fit's STD and the review are there again
    page.locator("#std tr[data-row='cTr_px']").wait_for(timeout=30000)
    page.locator("figure[data-id='eye_to_hand/000002.png'] .badge.rejected").wait_for()


# ---------------------------------------------------------------------- runs
def _start_from_the_form(page, kind: str, fields: dict, checks=()) -> None:
    page.select_option("#kind", kind)
    for name, value in fields.items():
        if page.locator(f"#fields select[name={name}]").count():
            page.select_option(f"#fields [name={name}]", value)
        else:
            page.fill(f"#fields [name={name}]", value)
    for name in checks:
        page.check(f"#fields [name={name}]")
    page.get_by_role("button", name="Start", exact=True).click()


def test_runs_start_with_their_options_and_open_with_curve_result_and_recording(
    dashboard, small_replay_page, tmp_path
) -> None:
    page = small_replay_page
    page.goto(dashboard[0])
    options = {
        "task": "gear",
        "method": "b4",
        "episodes": "4",
        "max_steps": "3",
        "gradient_steps": "2",
        "learning_starts": "4",
        "name": "from-the-page",
    }
    _start_from_the_form(page, "train_policy", options, checks=["fresh"])
    row = page.locator("#jobs tr", has_text="train_policy").first
    assert "name=from-the-page" in row.inner_text()
    row.locator("text=succeeded").wait_for(timeout=120000)
    row.get_by_role("button", name="Open").click()
    page.locator("#run[data-state='succeeded'] #run-curve:not([hidden])").wait_for()
    assert page.locator("#curve-title").inner_text().startswith("reward over 4 episodes")
    assert "episodes" in page.locator("#run-result").inner_text()
    page.locator("#run-files", has_text="policies/from-the-page/training-00000.mcap").wait_for()
    page.locator("#run").scroll_into_view_if_needed()
    page.screenshot(path=shots(tmp_path) / "runs_train_policy.png", full_page=True)

    _start_from_the_form(page, "evaluate", {"task": "peg", "trials": "1"}, checks=["record"])
    row = page.locator("#jobs tr", has_text="evaluate").first
    row.locator("text=succeeded").wait_for(timeout=120000)
    row.get_by_role("button", name="Open").click()
    job_id = row.get_attribute("data-id")
    page.locator(f"#run[data-id='{job_id}'][data-state='succeeded']").wait_for()
    recording = page.locator("#run-files tr", has_text=f"recordings/{job_id}/")
    assert recording.get_by_role("button", name="Replay").count() == 1
    title = page.locator("#run-trials-title").inner_text()
    assert title.startswith("Trials: ") and " of 1 succeeded" in title
    (trial,) = page.locator("#run-trials tr").all()  # the trial's row, its recording beside it
    assert trial.locator("td").first.inner_text() == "0" and " N" in trial.inner_text()
    trial.get_by_role("button", name="Replay").click()
    page.locator("#replay-state", has_text=f"recordings/{job_id}/peg_base_s0_t0000").wait_for(
        timeout=60000
    )
    assert "success_rate" in page.locator("#run-result").inner_text()
    page.screenshot(path=shots(tmp_path) / "runs_evaluate_replay.png", full_page=True)
    page.locator("#close-replay").click(timeout=CLICK_MS)  # its scene stops drawing
    page.locator("#replay").wait_for(state="hidden")
    page.wait_for_function("() => !location.search.includes('replay=')")  # nor the address
    page.wait_for_function(
        "url => fetch(url).then(r => r.status === 404)", arg=f"{dashboard[0]}/api/replay"
    )  # and the server has closed it


def test_recordings_sort_filter_and_delete_after_asking(dashboard, page, home) -> None:
    from recordings import McapRecorder, timestamp

    folder = home / "recordings" / "tablecheck"
    for name, n in (("small", 5), ("large", 500)):
        with McapRecorder(folder / f"{name}.mcap") as rec:
            for i in range(n):
                values = {"i": i, "pad": list(range(50))}
                rec.log(
                    "/scalars",
                    "cm4rasse.Scalars",
                    0.01 * i,
                    {"timestamp": timestamp(0.01 * i), "values": values},
                )
            rec.metadata("session", {"kind": "evaluate", "task": "gear", "method": name})
    # No replay left open by another test: its software-WebGL scene would slow every click.
    request = urllib.request.Request(
        f"{dashboard[0]}/api/replay", method="DELETE", headers={"Content-Type": "application/json"}
    )
    urllib.request.urlopen(request, timeout=30).close()
    page.goto(dashboard[0])
    page.locator("#recordings-filter").fill("tablecheck gear")
    rows = page.locator("#recordings tr")
    rows.filter(has_text="tablecheck/large.mcap").wait_for(timeout=30000)
    assert rows.count() == 2 and " kB" in rows.first.inner_text()  # small files: in kB
    page.locator("#recordings-head th[data-sort=size_bytes]").click()  # largest first
    assert "large.mcap" in rows.first.inner_text()
    page.locator("#recordings-head th[data-sort=size_bytes]").click()  # then smallest
    assert "small.mcap" in rows.first.inner_text()
    page.locator("#recordings-filter").fill("tablecheck nothing-like-it")
    page.locator("#recordings", has_text="no recording matches the filter").wait_for()
    page.locator("#recordings-filter").fill("tablecheck")
    small = rows.filter(has_text="tablecheck/small.mcap")
    page.once("dialog", lambda dialog: dialog.dismiss())
    small.get_by_role("button", name="Delete").click()
    assert (folder / "small.mcap").is_file()  # not asked for: kept
    page.once("dialog", lambda dialog: dialog.accept())
    small.get_by_role("button", name="Delete").click()
    page.locator(
        "#recordings-message", has_text="deleted recordings/tablecheck/small.mcap"
    ).wait_for()
    assert not (folder / "small.mcap").exists() and (folder / "large.mcap").is_file()
    small.wait_for(state="detached")  # the table listed again
    assert rows.count() == 1
