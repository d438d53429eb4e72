"""POST /api/experiments (run one of the paper's experiments in a child process), GET
/api/experiments (history, newest first, paged), GET /api/experiments/{id} (status, report, files),
GET /api/experiments/{id}/files/{name} (one of its listed files)."""
from __future__ import annotations

from fastapi import APIRouter, HTTPException, Response
from fastapi.responses import FileResponse

from ...operation.experiments import key_numbers, media_type
from ..models.runs import ExperimentCreated, ExperimentRecord, ExperimentRequest, ExperimentSummary
from .deps import Operator, RuntimeDep, StoreDep, StrictJSONRoute
from .paging import PAGED_200, PageDep, set_total

router = APIRouter(prefix="/api/experiments", tags=["experiments"], route_class=StrictJSONRoute)


def _files(store, record: dict) -> list[dict]:
    base = store.experiment_dir(record["id"])
    out = []
    for name in record["files"]:
        try:
            size = (base / name).stat().st_size
        except OSError:
            size = None
        out.append({"name": name, "url": f"/api/experiments/{record['id']}/files/{name}",
                    "media_type": media_type(name), "bytes": size})
    return out


def _summary(store, record: dict) -> dict:
    return {**record, **key_numbers(record["report"]), "files": _files(store, record)}


def _experiment_or_404(store, exp_id: str) -> dict:
    record = store.get_experiment(exp_id)
    if record is None:
        raise HTTPException(404, detail=f"no experiment {exp_id!r}")
    return record


@router.post("", status_code=202, response_model=ExperimentCreated, responses={
    401: {"description": "no valid token"},
    409: {"description": "another experiment is computing"},
    422: {"description": "bad fields (number not 1 or 2, unknown plant, negative seed, unknown fields)"}})
def start_experiment(req: ExperimentRequest, runtime: RuntimeDep, _: Operator) -> dict:
    """Run the paper's Experiment 1 or 2 with both controllers in a process of its own, on its own
    simulator (the live platform and loop are not touched), then write its report, logs and
    figures. Answers at once; follow it with GET /api/experiments/{id}."""
    return {"id": runtime.experiments.submit(req.number, req.plant, req.seed)}


@router.get("", response_model=list[ExperimentSummary], responses=PAGED_200)
def list_experiments(store: StoreDep, page: PageDep, response: Response) -> list[dict]:
    """The experiments, newest first, with their status and the key numbers of their reports:
    one page (limit, offset; X-Total-Count says how many there are)."""
    set_total(response, store.count("experiments"))
    return [_summary(store, r) for r in store.list_experiments(page.limit, page.offset)]


@router.get("/{exp_id}", response_model=ExperimentRecord, responses={404: {"description": "no such experiment"}})
def get_experiment(exp_id: str, store: StoreDep) -> dict:
    """An experiment's status, its whole report and its files once done."""
    return _summary(store, _experiment_or_404(store, exp_id))


@router.get("/{exp_id}/files/{name}", response_class=FileResponse, responses={
    200: {"content": {"image/png": {}, "text/csv": {}, "application/json": {}},
          "description": "a PNG figure, a log (columns of log.csv: t s, state, r cm, xi cm, u V, k V/cm, f kgf, "
                         "pose cm/deg, cond) or report.json"},
    404: {"description": "no such experiment, or no such file listed for it"}})
def get_file(exp_id: str, name: str, store: StoreDep) -> FileResponse:
    """One of the files listed for the experiment; any other name is 404 (the name is compared with
    the list, never joined into a path)."""
    record = _experiment_or_404(store, exp_id)
    listed = {n: n for n in record["files"]}
    if name not in listed:
        raise HTTPException(404, detail=f"experiment {exp_id!r} has no file {name!r}")
    path = store.experiment_dir(record["id"]) / listed[name]
    if not path.is_file():
        raise HTTPException(404, detail=f"file {name!r} of experiment {exp_id!r} is missing on disk")
    return FileResponse(path, media_type=media_type(listed[name]), headers={"Cache-Control": "no-cache"})
