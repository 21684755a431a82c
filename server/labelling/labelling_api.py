"""REST routes of the labelling page (``web_assets/label.html``) under ``/api/datasets``.

List datasets; the images the calibration asks a person for; an image (one of the dataset's,
inside the workspace); the labels, saved one image at a time after every change (the page's
autosave) and checked before they are written; calibration (a direct call: a least-squares fit
that takes milliseconds) with its Table I STDs; the auto-labels to review, with rejections and
corrections. A write into a dataset that a running job writes is refused (409).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Query
from fastapi import Path as PathParam
from fastapi.responses import FileResponse

from perception.calibration.calibration_file import CALIBRATION
from perception.errors import PerceptionError
from perception.workflow.labelling_steps import calibrate_dataset
from server.api_models import (
    INVALID,
    UNREADABLE_BODY,
    AutoLabels,
    CalibrationResult,
    DatasetList,
    ErrorMessage,
    ImageMarks,
    LabelsState,
    SavedLabel,
    ToLabel,
)
from server.jobs import JobConflict, JobRunner
from server.labelling import label_store as store
from server.strict_json import StrictJSONRoute

DatasetName = Annotated[
    str, PathParam(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", examples=["d"])
]
ImageId = Annotated[
    str,
    PathParam(
        max_length=300,
        description="the image's path in the dataset",
        examples=["eye_to_hand/000000.png"],
    ),
]
ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorMessage},
    409: {"model": ErrorMessage},
    **INVALID,
}
#: api_models' UNREADABLE_BODY, typed as FastAPI's ``responses`` takes it.
_UNREADABLE: dict[int | str, dict[str, Any]] = {**UNREADABLE_BODY}


@contextmanager
def _refusals() -> Iterator[None]:
    """Store and perception errors as 4xx answers with their message."""
    try:
        yield
    except (store.NoSuchDataset, store.NoSuchImage) as e:
        raise HTTPException(404, str(e)) from None
    except JobConflict as e:
        raise HTTPException(409, f"{e}; wait for it or cancel it") from None
    except PerceptionError as e:
        raise HTTPException(422, str(e)) from None


def labelling_routes(runner: JobRunner) -> APIRouter:
    home = runner.home
    r = APIRouter(prefix="/api/datasets", responses=ERRORS, route_class=StrictJSONRoute)

    def writable(name: str):
        """The dataset, once no running job writes into it (and its labels in the workspace)."""
        dataset = store.open_dataset(home, name)
        store.check_writable(home, dataset)
        runner.check_free(dataset.root / "labels")
        return dataset

    @r.get("", response_model=DatasetList)
    def datasets() -> DatasetList:
        found, errors = [], {}
        for d in sorted((home / "datasets").glob("*/dataset.json")):
            try:
                found.append(store.summary(store.open_dataset(home, d.parent.name)))
            except (PerceptionError, store.NoSuchDataset) as e:
                errors[d.parent.name] = str(e)
        return DatasetList(datasets=found, errors=errors)

    @r.get("/{name}/to-label", response_model=ToLabel)
    def to_label(name: DatasetName, k: Annotated[int, Query(ge=3, le=1000)] = 8) -> ToLabel:
        """The k eye-to-hand and k eye-in-hand images to label, in the calibration's order."""
        with _refusals():
            images = store.to_label(store.open_dataset(home, name), k)
        return ToLabel.model_validate({"dataset": name, "k": k, "images": images})

    @r.get("/{name}/images/{image_id:path}", response_class=FileResponse)
    def image(name: DatasetName, image_id: ImageId) -> FileResponse:
        with _refusals():
            return FileResponse(store.image_file(home, store.open_dataset(home, name), image_id))

    @r.get("/{name}/labels", response_model=LabelsState)
    def labels(name: DatasetName) -> LabelsState:
        with _refusals():
            return LabelsState(**store.read_labels(store.open_dataset(home, name)))

    @r.put("/{name}/labels/{image_id:path}", response_model=SavedLabel, responses=_UNREADABLE)
    def put_label(
        name: DatasetName, image_id: ImageId, marks: Annotated[ImageMarks, Body()]
    ) -> SavedLabel:
        """Save one image's marks: finished → ``labels/manual.json``, else the drafts."""
        with _refusals():
            finished = store.save_marks(writable(name), image_id, _json(marks))
        return SavedLabel(id=image_id, finished=finished)

    @r.delete("/{name}/labels/{image_id:path}", status_code=204)
    def delete_label(name: DatasetName, image_id: ImageId) -> None:
        with _refusals():
            store.delete_marks(writable(name), image_id)

    @r.post("/{name}/calibrate", response_model=CalibrationResult)
    def calibrate(name: DatasetName) -> CalibrationResult:
        """Fit eq. 10-12 from the finished manual labels; write ``calibration.json``."""
        with _refusals():
            dataset = store.open_dataset(home, name)
            runner.check_free(dataset.root / CALIBRATION)
            with store.lock_of(dataset):
                return CalibrationResult(**calibrate_dataset(dataset.root))

    @r.get("/{name}/calibration", response_model=CalibrationResult)
    def calibration(name: DatasetName) -> CalibrationResult:
        """The saved calibration's STDs (Table I), on the labels it was fitted on."""
        with _refusals():
            return CalibrationResult(**store.calibration_figures(store.open_dataset(home, name)))

    @r.get("/{name}/autolabels", response_model=AutoLabels)
    def autolabels(name: DatasetName) -> AutoLabels:
        """Every image's boxes from the calibration, with its review state."""
        with _refusals():
            return AutoLabels(**store.auto_labels(store.open_dataset(home, name)))

    @r.put("/{name}/rejected/{image_id:path}", status_code=204)
    def reject(name: DatasetName, image_id: ImageId) -> None:
        """Leave the image out of the export (``autolabel``)."""
        with _refusals():
            store.set_rejected(writable(name), image_id, True)

    @r.delete("/{name}/rejected/{image_id:path}", status_code=204)
    def unreject(name: DatasetName, image_id: ImageId) -> None:
        with _refusals():
            store.set_rejected(writable(name), image_id, False)

    @r.put("/{name}/corrections/{image_id:path}", response_model=SavedLabel, responses=_UNREADABLE)
    def correct(
        name: DatasetName, image_id: ImageId, marks: Annotated[ImageMarks, Body()]
    ) -> SavedLabel:
        """Replace an image's auto-label by a finished label (its boxes in the export)."""
        with _refusals():
            store.save_correction(writable(name), image_id, _json(marks))
        return SavedLabel(id=image_id, finished=True)

    @r.delete("/{name}/corrections/{image_id:path}", status_code=204)
    def uncorrect(name: DatasetName, image_id: ImageId) -> None:
        with _refusals():
            store.save_correction(writable(name), image_id, None)

    return r


def _json(marks: ImageMarks) -> dict:
    return marks.model_dump(mode="json", exclude_none=True)
