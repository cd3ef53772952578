"""HTTP endpoints of the study tools (the researcher's page and the participant's panel).

Every database call runs on the recording thread, in order with the event log. Admin
endpoints need the study's admin token, as `X-Admin-Token` or `?admin=`.
"""
from __future__ import annotations

import json
import logging
import math

from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

from model.meshing import export_mesh

from . import protocol as P
from .recording import UNAVAILABLE, RecordingError
from .replay import replay
from .study import EXPERIENCE, SUS_ITEMS, TLX_SCALES, StudyError


log = logging.getLogger("sens.study")


async def _db(request: Request, fn, *args):
    return await request.app.state.hub.database(fn, *args)


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a number JSON knows")


def _check_text(value) -> None:
    """Refuse a body holding a string that no reply, file or database can keep (a lone
    UTF-16 surrogate, which JSON's \\ud800 escapes can spell, or a NUL)."""
    if isinstance(value, str) and not P.is_text(value):
        raise StudyError("the request holds text that no database can keep (a lone surrogate or a NUL)")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_text(key)
            _check_text(item)
    elif isinstance(value, list):
        for item in value:
            _check_text(item)


STUDY_BYTES = 8_000_000   # a study's configuration, reference images included


async def _json_body(request: Request, limit: int = STUDY_BYTES, what: str = "the request") -> dict:
    """The request's JSON object, checked: within `limit` bytes, UTF-8, no NaN or Infinity
    (no reply could carry them back), no lone surrogates or NULs."""
    body = await request.body()
    if len(body) > limit:
        raise StudyError(f"{what} is larger than {limit:,} bytes", 413)
    try:
        value = json.loads(body or b"{}", parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:   # also bytes that are not UTF-8, and 4,300-digit numbers
        raise StudyError(f"not valid JSON: {str(exc)[:200]}") from None
    if not isinstance(value, dict):
        raise StudyError("the request must be a JSON object")
    _check_text(value)
    return value


class _Reply(JSONResponse):
    """JSON that renders whatever a recording holds: text escaped to ASCII (a lone surrogate
    recorded before it was refused at the door becomes its escape, not a 500), and NaN null."""

    def render(self, content) -> bytes:
        try:
            return json.dumps(content, ensure_ascii=True, allow_nan=False, separators=(",", ":")).encode()
        except ValueError:   # NaN or Infinity
            return json.dumps(_finite(content), ensure_ascii=True, separators=(",", ":")).encode()


def _finite(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _guarded(handler):
    async def wrapped(request: Request):
        try:
            return await handler(request)
        except StudyError as exc:
            return _Reply({"error": str(exc)}, exc.status)
        except RecordingError as exc:   # the database is away: nothing was changed
            log.warning("%s %s: %s", request.method, request.url.path, exc)
            return _Reply({"error": f"{UNAVAILABLE} Try again shortly."}, 503)
    return wrapped


async def _admin(request: Request) -> tuple[str, dict]:
    study = request.path_params["study"]
    token = request.headers.get("x-admin-token") or request.query_params.get("admin")
    config = await _db(request, request.app.state.hub.studies.authorize, study, token)
    return study, config


@_guarded
async def create_study(request: Request):
    config = await _json_body(request, STUDY_BYTES, "the study with its reference images")
    study, admin = await _db(request, request.app.state.hub.studies.create, config)
    return _Reply({"study": study, "admin": admin, "page": f"/study.html#study={study}&admin={admin}"}, 201)


@_guarded
async def get_study(request: Request):
    study, config = await _admin(request)
    progress = await _db(request, request.app.state.hub.studies.progress, study)
    # the researcher's page asks every 10 s: the reference images (megabytes) stay out, named
    # by whether a task has one; participants' pages and the exports carry them
    tasks = [{k: v for k, v in t.items() if k != "reference"} | {"has_reference": t.get("reference") is not None}
             for t in config["tasks"]]
    return _Reply({"study": study, "config": config | {"tasks": tasks}, "participants": progress})


@_guarded
async def add_participant(request: Request):
    study, _ = await _admin(request)
    body = await _json_body(request, 10_000)
    p = await _db(request, request.app.state.hub.studies.add_participant, study, body.get("label"))
    return _Reply({**p, "link": f"/#study={p['token']}"}, 201)


@_guarded
async def report(request: Request):
    study, _ = await _admin(request)
    return _Reply(await _db(request, request.app.state.hub.studies.report, study))


@_guarded
async def export(request: Request):
    study, _ = await _admin(request)
    studies, what = request.app.state.hub.studies, request.path_params["what"]
    if what == "study.json":
        data, media = await _db(request, studies.export_json, study), "application/json"
    elif what in ("events.csv", "scores.csv"):
        data, media = await _db(request, studies.export_csv, study, what[:-4]), "text/csv"
    elif what == "study.zip":
        data, media = await _db(request, studies.export_zip, study, export_mesh), "application/zip"
    else:
        raise StudyError("export study.json, events.csv, scores.csv or study.zip", 404)
    return Response(data, media_type=media, headers={"Content-Disposition": f'attachment; filename="{study}-{what}"'})


async def _participant_session(request: Request, study: str) -> str:
    session = request.path_params["session"]
    owned = {p["session"] for p in await _db(request, request.app.state.hub.studies.participants, study)}
    if session not in owned:
        raise StudyError("no such session in this study", 404)
    return session


@_guarded
async def session_events(request: Request):
    study, _ = await _admin(request)
    session = await _participant_session(request, study)
    events = await _db(request, request.app.state.hub.store.events, session, None, False)
    return _Reply([{"id": e.id, "mono": e.mono, "kind": e.kind, "participant": e.participant} for e in events])


@_guarded
async def session_at(request: Request):
    """The recorded session rebuilt at one event: a mesh frame whose header also holds the strokes."""
    study, _ = await _admin(request)
    session = await _participant_session(request, study)
    until = min(int(request.path_params["event"]), 2 ** 63 - 1)   # past the last event: the whole session
    events = await _db(request, request.app.state.hub.store.events, session, until)
    state = replay(session, events)
    header = {"revision": state.revision, "event": until, "strokes": [s.as_json() for s in state.doc.strokes]}
    return Response(P.shape_frame(state.doc.shape, header), media_type="application/octet-stream")


@_guarded
async def participant(request: Request):
    studies = request.app.state.hub.studies
    p = await _db(request, studies.participant, request.path_params["token"])
    config = await _db(request, studies.config, p["study"])
    answered = await _db(request, studies.answers, p["token"])
    tasks = await _db(request, studies.tasks_of, p["token"])
    return _Reply({"label": p["label"], "session": p["session"], "study": config, "tasks": tasks,
                   "answered": sorted(answered), "sus_items": SUS_ITEMS, "tlx_scales": TLX_SCALES,
                   "experience": EXPERIENCE})


@_guarded
async def answer(request: Request):
    body = await _json_body(request, 100_000)
    value = await _db(request, request.app.state.hub.studies.answer, request.path_params["token"],
                      body.get("kind"), body.get("data"))
    return _Reply({"kind": body.get("kind"), "score": value})


ROUTES = [
    Route("/api/studies", create_study, methods=["POST"]),
    Route("/api/studies/{study}", get_study),
    Route("/api/studies/{study}/participants", add_participant, methods=["POST"]),
    Route("/api/studies/{study}/report", report),
    Route("/api/studies/{study}/export/{what}", export),
    Route("/api/studies/{study}/sessions/{session}/events", session_events),
    Route("/api/studies/{study}/sessions/{session}/at/{event:int}", session_at),
    Route("/api/participant/{token}", participant),
    Route("/api/participant/{token}/answers", answer, methods=["POST"]),
]
