"""Usability studies: a researcher's study (tasks, reference images, questionnaires), its
participants' links, their answers scored, and what the report and the exports show.

The paper's study: Task 1, free design using every feature at least once; Task 2, modelling
target shapes from reference images; then SUS and NASA-TLX. Each participant works in their
own recorded session (`backend.recording`); task starts and ends are events of that log.
"""
from __future__ import annotations

import base64
import binascii
import csv
import hashlib
import hmac
import io
import itertools
import json
import secrets
import time
import zipfile
from collections import Counter
from dataclasses import dataclass

import numpy as np

from model.data import sketch as S

from .recording import Store

QUESTIONNAIRES = ("sus", "tlx", "demographics", "comments")
SUS_ITEMS = (
    "I think that I would like to use this system frequently.",
    "I found the system unnecessarily complex.",
    "I thought the system was easy to use.",
    "I think that I would need the support of a technical person to be able to use this system.",
    "I found the various functions in this system were well integrated.",
    "I thought there was too much inconsistency in this system.",
    "I would imagine that most people would learn to use this system very quickly.",
    "I found the system very cumbersome to use.",
    "I felt very confident using the system.",
    "I needed to learn a lot of things before I could get going with this system.",
)
EXPERIENCE = ("none", "a little", "some", "a lot", "professional")   # the demographics' two scales
DEMOGRAPHICS = ("age", "modelling", "drawing")
TLX_SCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
# the feature use the report counts while a task runs, by event kind; "generated" counts the shapes the model
# returned (live ones too), "generate" the times the button was pressed
FEATURES = ("stroke.end", "erase", "undo", "redo", "clear", "generate", "generated", "select", "refine", "replace",
            "take", "outline", "trace", "export", "save")
TASK_MARKS = ("task.start", "task.end")

SCHEMA = """
CREATE TABLE IF NOT EXISTS studies (id TEXT PRIMARY KEY, name TEXT NOT NULL, admin TEXT NOT NULL,
    config TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS study_participants (token TEXT PRIMARY KEY, study TEXT NOT NULL, label TEXT NOT NULL,
    session TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS answers (id INTEGER PRIMARY KEY AUTOINCREMENT, participant TEXT NOT NULL,
    kind TEXT NOT NULL, data TEXT NOT NULL, score REAL, wall REAL NOT NULL)
"""


class StudyError(ValueError):
    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


# ---------------------------------------------------------------- scoring

def sus_score(answers: list[int]) -> float:
    """The standard SUS score, 0-100, of the 10 answers (1 = strongly disagree .. 5 = strongly agree):
    odd items count (answer - 1), even items (5 - answer), the sum times 2.5."""
    if not isinstance(answers, list) or len(answers) != 10 \
            or any(type(a) is not int or a not in (1, 2, 3, 4, 5) for a in answers):
        raise StudyError("SUS needs a list of 10 answers, each an integer from 1 to 5")
    return 2.5 * sum((a - 1) if i % 2 == 0 else (5 - a) for i, a in enumerate(answers))


def tlx_score(answers: dict[str, float]) -> float:
    """Raw NASA-TLX: the mean of the six subscales, each 0-100."""
    if not isinstance(answers, dict) or set(answers) != set(TLX_SCALES):
        raise StudyError(f"NASA-TLX needs an object of the six subscales {list(TLX_SCALES)}")
    for name, value in answers.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 100:
            raise StudyError(f"NASA-TLX {name} must be a number from 0 to 100")
    return float(np.mean([answers[k] for k in TLX_SCALES]))


def score(kind: str, data) -> float | None:
    if kind == "sus":
        return sus_score(data)
    if kind == "tlx":
        return tlx_score(data)
    if kind == "demographics":
        if not isinstance(data, dict) or not set(data) <= set(DEMOGRAPHICS):
            raise StudyError(f"demographics are an object of the fields {list(DEMOGRAPHICS)}")
        age = data.get("age")
        if age is not None and (type(age) is not int or not 10 <= age <= 110):
            raise StudyError("age must be a whole number of years from 10 to 110")
        for field in ("modelling", "drawing"):
            if data.get(field) is not None and data[field] not in EXPERIENCE:
                raise StudyError(f"{field} experience must be one of {list(EXPERIENCE)}")
        return None
    if kind == "comments":
        if not isinstance(data, str) or len(data) > 20_000:
            raise StudyError("comments must be text of at most 20,000 characters")
        return None
    raise StudyError(f"unknown questionnaire {kind!r}; known: {list(QUESTIONNAIRES)}")


# ---------------------------------------------------------------- task times

DAY = 24 * 3600.0


def _seconds(start, end, task: str, notes: list[str]) -> float | None:
    """From a task's start event to its end event: by the server's monotonic clock where the
    wall clock agrees. Where they disagree one of them changed meanwhile: the monotonic one
    when the session moved to another machine or it rebooted, the wall one when it was set.
    Then the one that gives a plausible time (0 to a day) counts, the wall clock if both do;
    None (not timed) if neither does."""
    mono, wall = end.mono - start.mono, end.wall - start.wall
    if abs(mono - wall) <= 2.0 + 0.01 * abs(wall):
        return round(mono, 2)
    plausible = lambda t: 0.0 <= t <= DAY
    if plausible(wall):
        notes.append(f"{task}: the server's monotonic clock changed while it ran (a restart on another machine?); "
                     "timed by the wall clock")
        return round(wall, 2)
    if plausible(mono):
        notes.append(f"{task}: the server's wall clock was set while it ran; timed by the monotonic clock")
        return round(mono, 2)
    notes.append(f"{task}: neither of the server's clocks gives a time for it ({mono:.0f} s, {wall:.0f} s); not timed")
    return None


def task_times(events, tasks: list[str]) -> tuple[dict[str, float], list[str]]:
    """Seconds per task ended (from its start to its end) from a session's events, and what the
    researcher should know about its task marks. The server refuses marks out of order, so the
    notes name only what older recordings may hold: a task started or ended twice (timed from
    its first start to its first end after), ended without a start, or not ended (not timed)."""
    times, notes, running = {}, [], {}
    for e in events:
        if e.kind not in TASK_MARKS:
            continue
        task = e.data.get("task")
        if task not in tasks:
            notes.append(f"{task}: not a task of this study")
        elif e.kind == "task.start":
            if task in times or task in running:
                notes.append(f"{task}: started again; timed from its first start")
            else:
                running[task] = e
        elif task in running:
            if (seconds := _seconds(running.pop(task), e, task, notes)) is not None:
                times[task] = seconds
        else:
            notes.append(f"{task}: ended again; timed to its first end" if task in times
                         else f"{task}: ended without a start; not timed")
    notes += [f"{task}: started, not ended (yet); not timed" for task in running]
    return times, notes


def task_state(marks: list[tuple[str, str]]) -> tuple[set[str], str | None]:
    """(tasks ended, the task running or None) after a session's (kind, task) marks in order."""
    done, running = set(), None
    for kind, task in marks:
        if kind == "task.start" and running is None and task not in done:
            running = task
        elif kind == "task.end" and task == running:
            done.add(task)
            running = None
    return done, running


def task_names(tasks: list[dict]) -> dict[str, dict]:
    """Each task by its title, as the report names them; where titles repeat (studies made
    before they had to differ) by its title and id, so that no task's times fold into another's."""
    counts = Counter(t["title"] for t in tasks)
    return {(t["title"] if counts[t["title"]] == 1 else f'{t["title"]} ({t["id"]})'): t for t in tasks}


def csv_cell(value):
    """A value for a CSV cell that a spreadsheet shows and does not run: text that starts
    like a formula (= + - @, a tab or a return) gets a leading apostrophe."""
    if isinstance(value, str) and value[:1] in ("=", "+", "-", "@", "\t", "\r"):
        return "'" + value
    return value


ZIP_FILES = ("study.json", "events.csv", "scores.csv")   # the study zip's own files, beside a folder per participant


def folder_names(labels: list[str]) -> dict[str, str]:
    """Each label as a folder name of its own inside the study zip: letters, digits, space,
    dot, dash and underscore only, no leading dot, and a suffix where two labels come out
    alike (ignoring case, as macOS and Windows do) or like one of ZIP_FILES."""
    names, taken = {}, set(ZIP_FILES)
    for label in labels:
        base = "".join(c if c.isalnum() or c in " ._-" else "_" for c in label).strip(" .") or "participant"
        name, n = base, 2
        while name.lower() in taken:
            name, n = f"{base}-{n}", n + 1
        names[label] = name
        taken.add(name.lower())
    return names


# ---------------------------------------------------------------- studies

def _hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass
class Task:
    id: str
    title: str
    instructions: str
    reference: str | None = None   # a data: URL of a reference image (target tasks)


INSTRUCTIONS = 4000   # characters of a task's instructions
REFERENCE_FORMATS = ("png", "jpeg", "webp")
REFERENCE_PIXELS = 16 * 10 ** 6


def check_reference(reference, what: str) -> None:
    """A task's reference image: a data: URL of a PNG, JPEG or WebP file of at most 3 MB and
    16 megapixels that decodes (the participant's page shows it as it is)."""
    refuse = lambda why: StudyError(f"{what}: the reference image {why}")
    if not isinstance(reference, str) or len(reference) > 4_000_000:
        raise refuse("must be a data:image/... URL of at most 3 MB")
    head, _, payload = reference.partition(",")
    if head not in {f"data:image/{f};base64" for f in REFERENCE_FORMATS}:
        raise refuse(f"must be a base64 data: URL of a {', '.join(REFERENCE_FORMATS)} file")
    try:
        data = base64.b64decode(payload, validate=True)
    except binascii.Error:
        raise refuse("is not valid base64") from None
    if S.image_size(data) is None:
        raise refuse("is not a PNG, JPEG or WebP file")
    try:
        image = S.read_image(data, REFERENCE_PIXELS)
    except ValueError as exc:   # too many pixels
        raise refuse(f"is too large: {exc}") from None
    if image is None:
        raise refuse("could not be read (a broken or cut-off file?)")


def check_config(config: dict) -> dict:
    """A study's configuration from the researcher's form, checked."""
    if not isinstance(config, dict):
        raise StudyError("a study is an object {name, tasks, questionnaires}")
    name = config.get("name")
    if not isinstance(name, str) or not 0 < len(name.strip()) <= 200:
        raise StudyError("the study needs a name of 1 to 200 characters")
    tasks = config.get("tasks")
    if not isinstance(tasks, list) or not 0 < len(tasks) <= 20:
        raise StudyError("a study has 1 to 20 tasks")
    checked, titles = [], {}
    for i, t in enumerate(tasks):
        if not isinstance(t, dict) or not isinstance(t.get("title"), str) or not t["title"].strip():
            raise StudyError(f"task {i + 1} needs a title")
        instructions = t.get("instructions", "")
        if not isinstance(instructions, str):
            raise StudyError(f"task {i + 1}: the instructions are text")
        reference = t.get("reference")
        if reference is not None:
            check_reference(reference, f"task {i + 1}")
        title = t["title"].strip()[:200]
        if (same := titles.setdefault(title.casefold(), i)) != i:
            raise StudyError(f"tasks {same + 1} and {i + 1} are both titled {title!r}: give each its own title "
                             "(the report names tasks by title)")
        if len(instructions) > INSTRUCTIONS:
            raise StudyError(f"task {i + 1}: the instructions are {len(instructions)} characters long; "
                             f"at most {INSTRUCTIONS} fit")
        checked.append({"id": f"t{i + 1}", "title": title, "instructions": instructions, "reference": reference})
    questionnaires = config.get("questionnaires", list(QUESTIONNAIRES))
    if not isinstance(questionnaires, list) or not all(isinstance(q, str) for q in questionnaires) \
            or not set(questionnaires) <= set(QUESTIONNAIRES):
        raise StudyError(f"questionnaires must be a subset of {list(QUESTIONNAIRES)}")
    return {"name": name.strip(), "tasks": checked, "questionnaires": [q for q in QUESTIONNAIRES if q in questionnaires]}


PAPER_TASKS = [
    {"title": "Free design", "instructions": "Design any object you like. Use every feature at least once: draw, "
     "erase, undo, generate, select parts, refine, redraw parts, outline, export."},
    {"title": "Model the target", "instructions": "Model a shape as close as you can to the reference image."},
]


class Studies:
    """Studies in the same database as the event log (called from the recording thread)."""

    def __init__(self, store: Store):
        self.store = store
        store.create_tables(SCHEMA)

    def _one(self, sql, args):
        return self.store._execute(sql, args).fetchone()

    def create(self, config: dict) -> tuple[str, str]:
        """A new study; returns (study id, admin token). Only the token's hash is kept."""
        config = check_config(config)
        study, admin = secrets.token_urlsafe(12), secrets.token_urlsafe(24)
        self.store._execute("INSERT INTO studies (id, name, admin, config, created) VALUES (?, ?, ?, ?, ?)",
                            (study, config["name"], _hash(admin), json.dumps(config), time.time()))
        self.store._commit()
        return study, admin

    def config(self, study: str) -> dict:
        row = self._one("SELECT config FROM studies WHERE id = ?", (study,))
        if row is None:
            raise StudyError(f"no study {study!r}", 404)
        return json.loads(row[0])

    def authorize(self, study: str, admin: str | None) -> dict:
        row = self._one("SELECT admin, config FROM studies WHERE id = ?", (study,))
        if row is None:
            raise StudyError(f"no study {study!r}", 404)
        if not admin or not hmac.compare_digest(row[0], _hash(admin)):
            raise StudyError("this needs the study's admin token", 403)
        return json.loads(row[1])

    def add_participant(self, study: str, label: str | None) -> dict:
        """A participant: an unguessable link token and their own recorded session."""
        if label is not None and not isinstance(label, str):
            raise StudyError("a participant's label is text")
        with self.store.locked(f"labels of {study}"):
            # the report, the scores and the zip's folders go by label: two of one label would merge
            taken = {p["label"] for p in self.participants(study)}
            label = (label or "").strip()[:60] or next(f"P{n}" for n in itertools.count(len(taken) + 1)
                                                       if f"P{n}" not in taken)
            if label in taken:
                raise StudyError(f"this study has a participant labelled {label!r} already")
            token, session = secrets.token_urlsafe(16), secrets.token_urlsafe(16)
            self.store._execute("INSERT INTO study_participants (token, study, label, session, created) "
                                "VALUES (?, ?, ?, ?, ?)", (token, study, label, session, time.time()))
            self.store._commit()
        self.store.open_session(session, study, token)
        return {"token": token, "label": label, "session": session}

    def participant(self, token: str) -> dict:
        row = self._one("SELECT study, label, session FROM study_participants WHERE token = ?", (token,))
        if row is None:
            raise StudyError("this study link is not valid", 404)
        return {"study": row[0], "label": row[1], "session": row[2], "token": token}

    def participants(self, study: str) -> list[dict]:
        rows = self.store._execute("SELECT token, label, session, created FROM study_participants WHERE study = ? "
                                   "ORDER BY created", (study,)).fetchall()
        return [{"token": r[0], "label": r[1], "session": r[2], "created": r[3]} for r in rows]

    def answer(self, token: str, kind: str, data) -> float | None:
        """Store one questionnaire answer, also as an `answer` event of the participant's log
        (committed); returns its score (SUS, TLX). Answers are final: a second one of a kind
        is refused, so what the report scores is what the participant first said."""
        participant = self.participant(token)
        if kind not in self.config(participant["study"])["questionnaires"]:
            raise StudyError(f"this study does not ask {kind!r}")
        value = score(kind, data)
        with self.store.locked(f"answers of {token}"):   # the answer and its event in one transaction
            if self._one("SELECT 1 FROM answers WHERE participant = ? AND kind = ?", (token, kind)) is not None:
                raise StudyError(f"{kind} is answered already; answers are final", 409)
            self.store._execute("INSERT INTO answers (participant, kind, data, score, wall) VALUES (?, ?, ?, ?, ?)",
                                (token, kind, json.dumps(data), value, time.time()))
            self.store.append(participant["session"], None, "answer", {"kind": kind, "data": data, "score": value})
        return value

    def all_answers(self, token: str) -> list[dict]:
        """Every answer stored, in order (recordings from before answers were final may hold
        two of a kind)."""
        rows = self.store._execute("SELECT kind, data, score, wall FROM answers WHERE participant = ? ORDER BY id",
                                   (token,)).fetchall()
        return [{"kind": r[0], "data": json.loads(r[1]), "score": r[2], "wall": r[3]} for r in rows]

    def answers(self, token: str) -> dict[str, dict]:
        """The latest answer of each kind."""
        return {a["kind"]: a for a in self.all_answers(token)}

    def _task_marks(self, session: str) -> list[tuple[str, str]]:
        rows = self.store._execute("SELECT kind, data FROM events WHERE session = ? AND kind IN (?, ?) ORDER BY id",
                                   (session, *TASK_MARKS)).fetchall()
        return [(r[0], json.loads(r[1]).get("task")) for r in rows]

    def tasks_of(self, token: str) -> dict:
        """A participant's task progress: {"done": [task ids], "running": task id or None}."""
        done, running = task_state(self._task_marks(self.participant(token)["session"]))
        return {"done": sorted(done), "running": running}

    def mark_task(self, session: str, participant: str | None, task: str, action: str) -> int:
        """Record a task's start or end in a study participant's session, in the order the
        study's clock needs: the tasks in turn, each started once and ended once. Returns
        the event id; StudyError says what is out of order."""
        row = self._one("SELECT study FROM sessions WHERE id = ?", (session,))
        if row is None or row[0] is None:
            raise StudyError("this session is not a study participant's: it has no tasks to time")
        config = self.config(row[0])
        tasks = [t["id"] for t in config["tasks"]]
        if task not in tasks:
            raise StudyError(f"this study has no task {task!r}; its tasks are {tasks}")
        name = {t["id"]: f'task {i + 1} ("{t["title"]}")' for i, t in enumerate(config["tasks"])}
        with self.store.locked(f"tasks of {session}"):
            done, running = task_state(self._task_marks(session))
            if action == "start" and task in done:
                raise StudyError(f"{name[task]} is done already")
            if action == "start" and running is not None:
                raise StudyError(f"{name[running]} is running: end it before starting {name[task]}" if running != task
                                 else f"{name[task]} is running already")
            if action == "start" and task != (next_task := next(t for t in tasks if t not in done)):
                raise StudyError(f"the tasks go in order: the next is {name[next_task]}")
            if action == "end" and running != task:
                raise StudyError(f"{name[task]} is not running")
            return self.store.append(session, participant, f"task.{action}", {"task": task})

    # ------------------------------------------------------------ analysis

    def progress(self, study: str) -> list[dict]:
        """Per participant: task times (s, start to end, by the log's monotonic clock) and what
        to know about them, feature use, scores."""
        tasks = [t["id"] for t in self.config(study)["tasks"]]
        out = []
        for p in self.participants(study):
            events = self.store.events(p["session"], with_arrays=False)
            times, notes = task_times(events, tasks)
            features, running = {f: 0 for f in FEATURES}, False
            for e in events:   # what was used while a task ran: not before the first or after the last
                if e.kind in TASK_MARKS:
                    running = e.kind == "task.start"
                elif running and e.kind in features:
                    features[e.kind] += 1
            answers = self.answers(p["token"])
            out.append({"label": p["label"], "token": p["token"], "session": p["session"], "events": len(events),
                        "task_seconds": times, "task_notes": notes, "features": features,
                        "sus": answers.get("sus", {}).get("score"), "tlx": answers.get("tlx", {}).get("score"),
                        "answers": {k: v["data"] for k, v in answers.items()}})
        return out

    def report(self, study: str) -> dict:
        """The paper's charts: SUS per question (mean, sd), TLX per subscale, SUS per participant,
        task times, feature use."""
        config = self.config(study)
        rows = self.progress(study)
        sus = [r["answers"]["sus"] for r in rows if "sus" in r["answers"]]
        tlx = [r["answers"]["tlx"] for r in rows if "tlx" in r["answers"]]

        def stats(values):   # sd: the sample's (n - 1), none for fewer than two values
            return {"mean": float(np.mean(values)), "sd": float(np.std(values, ddof=1)) if len(values) > 1 else None,
                    "n": len(values)} if values else {"mean": None, "sd": None, "n": 0}

        return {"study": study, "name": config["name"], "participants": len(rows),
                "sus_per_question": [stats([a[i] for a in sus]) for i in range(10)],
                "sus_per_participant": {r["label"]: r["sus"] for r in rows if r["sus"] is not None},
                "sus": stats([r["sus"] for r in rows if r["sus"] is not None]),
                "tlx_per_scale": {k: stats([a[k] for a in tlx]) for k in TLX_SCALES},
                "tlx": stats([r["tlx"] for r in rows if r["tlx"] is not None]),
                "task_seconds": {name: stats([r["task_seconds"][t["id"]] for r in rows if t["id"] in r["task_seconds"]])
                                 for name, t in task_names(config["tasks"]).items()},
                "task_notes": {r["label"]: r["task_notes"] for r in rows if r["task_notes"]},
                "feature_use": {f: int(sum(r["features"][f] for r in rows)) for f in FEATURES}}

    def export_json(self, study: str) -> bytes:
        """Everything recorded, by participant label. Without the participants' link tokens and
        session ids: whoever holds those can act as the participant, and an export gets shared."""
        participants = []
        for r in self.progress(study):
            events = [{"id": e.id, "participant": e.participant, "mono": e.mono, "wall": e.wall, "kind": e.kind,
                       "data": e.data} for e in self.store.events(r["session"], with_arrays=False)]
            public = {k: v for k, v in r.items() if k not in ("token", "session")}
            participants.append({**public, "all_answers": self.all_answers(r["token"]), "log": events})
        return json.dumps({"study": study, "config": self.config(study), "participants": participants}).encode()

    def export_csv(self, study: str, table: str) -> bytes:
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        write = lambda row: writer.writerow([csv_cell(v) for v in row])
        rows = self.progress(study)
        if table == "events":
            write(["participant", "event", "mono", "wall", "kind", "data"])
            for r in rows:
                for e in self.store.events(r["session"], with_arrays=False):
                    write([r["label"], e.id, f"{e.mono:.6f}", f"{e.wall:.6f}", e.kind, json.dumps(e.data)])
        elif table == "scores":
            tasks = self.config(study)["tasks"]
            write(["participant", "sus", *[f"sus_q{i + 1}" for i in range(10)], "tlx", *[f"tlx_{k}" for k in TLX_SCALES],
                   *DEMOGRAPHICS, "comments", *[f"{t['id']}_seconds" for t in tasks], "task_notes",
                   *FEATURES])
            for r in rows:
                a = r["answers"]
                sus, tlx, about = a.get("sus") or [None] * 10, a.get("tlx") or {}, a.get("demographics") or {}
                write([r["label"], r["sus"], *sus, r["tlx"], *[tlx.get(k) for k in TLX_SCALES],
                       *[about.get(k) for k in DEMOGRAPHICS], a.get("comments"),
                       *[r["task_seconds"].get(t["id"]) for t in tasks], "; ".join(r["task_notes"]),
                       *[r["features"][f] for f in FEATURES]])
        else:
            raise StudyError(f"unknown table {table!r}: events or scores", 404)
        return buffer.getvalue().encode("utf-8", "backslashreplace")

    def export_zip(self, study: str, export_mesh) -> bytes:
        """JSON, both CSVs, and per participant the sketch (PNG) and mesh (OBJ) of every shape event
        and every image imported onto the canvas."""
        import cv2

        from .replay import SHAPE_EVENTS, shape_of

        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in zip(ZIP_FILES, (self.export_json(study), self.export_csv(study, "events"),
                                              self.export_csv(study, "scores"))):
                z.writestr(name, data)
            participants = self.participants(study)
            folders = folder_names([p["label"] for p in participants])
            for p in participants:
                folder = folders[p["label"]]
                for e in self.store.events(p["session"]):
                    if e.kind == "trace":   # the drawing the participant imported, as sent
                        image = bytes(e.arrays["image"])
                        kind = "png" if image.startswith(b"\x89PNG") else "jpg" if image.startswith(b"\xff\xd8") else "webp"
                        z.writestr(f"{folder}/{e.id:06d}_imported.{kind}", image)
                    if e.kind not in SHAPE_EVENTS or not e.arrays:   # an edit that changed nothing has no shape
                        continue
                    shape = shape_of(e.arrays)
                    z.writestr(f"{folder}/{e.id:06d}_{e.kind}.obj", export_mesh(shape.mesh, file_type="obj"))
                    if shape.sketch is not None:
                        z.writestr(f"{folder}/{e.id:06d}_sketch.png", cv2.imencode(".png", shape.sketch)[1].tobytes())
        return buffer.getvalue()
