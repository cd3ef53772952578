"""The modelling state of a session (a room): the sketch, the shape, an undo history, and
its participants, each with their own selection.

A `Document` is one immutable state of the work (strokes and the shape); the history is a
stack of documents, so undo and redo restore the exact previous shape (the very mesh, not a
re-decoding) after model operations as after strokes. The history is the room's: undo takes
back the last change, whoever made it. Every method checks its arguments before it changes
anything and raises `SessionError` with a code and a reason otherwise.
"""
from __future__ import annotations

import secrets
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .engine import Shape, Stroke, rounded
from .protocol import Limits

HISTORY = 100  # documents kept for undo
# people's colours: none orange or teal, the viewer's colours of selected and completed parts
COLOURS = ("#2f6fde", "#7048e8", "#2b8a3e", "#ae3ec9", "#c2255c", "#5c940d", "#1864ab", "#862e9c")
EDITS = {"refine": "refine", "replace": "redraw", "take": "take"}   # the model edits, as undo names them


def edit_change(op: str, parts: list[int]) -> str:
    """What a model edit did, in words: "the refine of parts 3, 4"."""
    if not parts:
        return f"the {EDITS[op]}"
    return f"the {EDITS[op]} of part{'s' if len(parts) > 1 else ''} {', '.join(map(str, parts))}"


class SessionError(ValueError):
    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Document:
    strokes: tuple[Stroke, ...] = ()
    shape: Shape | None = None
    fresh: bool = True   # the shape follows from the strokes (false after a stroke, until generated)
    change: str = ""     # what made it, in words ("a stroke", "the refine of part 3"): what undo takes back

    def stroke_ids(self) -> set[str]:
        return {s.id for s in self.strokes}


@dataclass
class Drawing:
    """A stroke being drawn: its width, its points so far, and who draws it (the server's
    connection; None in a session rebuilt from the log, where nobody is connected)."""
    width: float
    parts: list[np.ndarray]
    by: object = None


@dataclass
class Participant:
    id: str
    name: str
    colour: str
    selection: set[int] = field(default_factory=set)
    dropped: set[int] = field(default_factory=set)   # selected parts a new shape lacked: undo and redo give them back

    def as_json(self) -> dict:
        return {"id": self.id, "name": self.name, "colour": self.colour, "selection": sorted(self.selection)}


class Session:
    def __init__(self, token: str | None = None, limits: Limits = Limits()):
        self.token = token or secrets.token_urlsafe(16)   # 128 bits: the sharing link is the key
        self.limits = limits
        self.doc = Document()
        self.undo_stack: list[Document] = []
        self.redo_stack: list[Document] = []
        self.drawing: dict[str, Drawing] = {}  # strokes being drawn, by id
        self.participants: dict[str, Participant] = {}
        self.live = True
        self.revision = 0           # counts document changes; a mesh frame names the one it shows
        self.shape_since = 0        # the revision since which the shape is the one it is now
        self.touched = time.time()

    # ------------------------------------------------------------ history

    def _commit(self, doc: Document, change: str) -> Document:
        self.undo_stack = (self.undo_stack + [self.doc])[-HISTORY:]
        self.redo_stack.clear()
        return self._set(replace(doc, change=change))

    def _set(self, doc: Document, restore: bool = False) -> Document:
        """`doc` becomes the document. A part the new shape lacks leaves each selection; with
        `restore` (undo, redo), a part that left that way and is back comes back into it."""
        if doc.shape is not self.doc.shape:
            self.shape_since = self.revision + 1
        self.doc = doc
        self.revision += 1
        self.touched = time.time()
        parts = set() if doc.shape is None else set(doc.shape.parts)
        for p in self.participants.values():
            p.dropped |= p.selection - parts
            p.selection &= parts
            if restore:
                p.selection |= p.dropped & parts
                p.dropped -= parts
        return doc

    def undo(self) -> Document:
        if not self.undo_stack:
            raise SessionError("nothing_to_undo", "there is nothing to undo")
        self.redo_stack.append(self.doc)
        return self._set(self.undo_stack.pop(), restore=True)

    def redo(self) -> Document:
        if not self.redo_stack:
            raise SessionError("nothing_to_redo", "there is nothing to redo")
        self.undo_stack.append(self.doc)
        return self._set(self.redo_stack.pop(), restore=True)

    # ------------------------------------------------------------ strokes

    def _check_new_id(self, stroke_id: str) -> None:
        if stroke_id in self.drawing or stroke_id in self.doc.stroke_ids():
            raise SessionError("duplicate_stroke", f"stroke {stroke_id!r} already exists")

    def begin_stroke(self, stroke_id: str, width: float, points: np.ndarray, by: object = None) -> None:
        self._check_new_id(stroke_id)
        if len(self.doc.strokes) + len(self.drawing) >= self.limits.strokes:
            raise SessionError("too_many_strokes", f"a sketch holds at most {self.limits.strokes} strokes")
        self.drawing[stroke_id] = Drawing(width, [points] if len(points) else [], by)

    def add_points(self, stroke_id: str, points: np.ndarray) -> None:
        if stroke_id not in self.drawing:
            raise SessionError("unknown_stroke", f"no stroke {stroke_id!r} is being drawn")
        held = sum(len(p) for p in self.drawing[stroke_id].parts)
        if held + len(points) > self.limits.points_per_stroke:
            raise SessionError("stroke_too_long", f"a stroke holds at most {self.limits.points_per_stroke} points")
        self.drawing[stroke_id].parts.append(points)

    def end_stroke(self, stroke_id: str, points: np.ndarray) -> Stroke:
        if len(points):
            self.add_points(stroke_id, points)
        elif stroke_id not in self.drawing:
            raise SessionError("unknown_stroke", f"no stroke {stroke_id!r} is being drawn")
        drawing = self.drawing.pop(stroke_id)
        if not drawing.parts:
            raise SessionError("empty_stroke", f"stroke {stroke_id!r} has no points; it was dropped")
        stroke = Stroke(stroke_id, np.concatenate(drawing.parts), drawing.width)
        self._commit(replace(self.doc, strokes=self.doc.strokes + (stroke,), fresh=False), "a stroke")
        return stroke

    def drawn_by(self, by: object) -> list[str]:
        """The ids of the strokes that `by` has begun and not ended."""
        return [i for i, d in self.drawing.items() if d.by is by]

    def drop_drawing(self, ids: list[str]) -> None:
        """Forget strokes begun and never ended (their pen went away): they hold no place in
        the sketch's 400 any more, and nothing else changes."""
        for stroke_id in ids:
            self.drawing.pop(stroke_id, None)

    def erase(self, ids: list[str], pieces: list[dict]) -> None:
        """Remove strokes `ids`, adding `pieces` (what is left of them after a partial erase)."""
        known = self.doc.stroke_ids()
        unknown = [i for i in ids if i not in known]
        if unknown:
            raise SessionError("unknown_stroke", f"no strokes {unknown[:5]} to erase")
        kept = tuple(s for s in self.doc.strokes if s.id not in set(ids))
        new = [Stroke(p["id"], p["points"], p["width"]) for p in pieces]
        taken = {s.id for s in kept} | set(self.drawing)
        clash = [s.id for s in new if s.id in taken]
        if clash or len({s.id for s in new}) < len(new):
            raise SessionError("duplicate_stroke", f"piece ids must be new and distinct: {clash[:5]}")
        if len(kept) + len(new) > self.limits.strokes:
            raise SessionError("too_many_strokes", f"a sketch holds at most {self.limits.strokes} strokes")
        self._commit(replace(self.doc, strokes=kept + tuple(new), fresh=False), "an erasure")

    def add_strokes(self, strokes: list[Stroke], replace_all: bool, new_drawing: bool = False) -> None:
        """Strokes from the server, one undo step: the shape's outline (the shape stays, as the
        strokes show it) or, with `new_drawing`, a traced image (the shape is to follow them)."""
        kept = () if replace_all else self.doc.strokes
        if len(kept) + len(strokes) > self.limits.strokes:
            raise SessionError("too_many_strokes", f"a sketch holds at most {self.limits.strokes} strokes")
        fresh = self.doc.fresh and self.doc.shape is not None and not new_drawing   # strokes without a shape are its to follow
        self._commit(replace(self.doc, strokes=kept + tuple(strokes), fresh=fresh),
                     "the imported drawing" if new_drawing else "the outline")

    def clear(self) -> None:
        """A new sketch. Strokes someone is drawing meanwhile are not the sketch's yet: they
        end on the new one, as the pen that draws them expects."""
        if not self.doc.strokes and self.doc.shape is None:
            raise SessionError("nothing_to_clear", "the sketch is already empty")
        self._commit(Document(), "the new sketch")

    # ------------------------------------------------------------ shape and selection

    def generated(self, doc: Document, shape: Shape) -> bool:
        """A generation for document `doc` finished: it becomes the shape of the current
        document if that is still `doc` (the newest sketch wins, and a model edit made
        meanwhile is not overwritten). No undo step: undo goes back to before the stroke, with
        the shape of then."""
        if doc is not self.doc:
            return False
        self._set(replace(self.doc, shape=shape, fresh=True))
        return True

    def edited(self, shape: Shape, change: str = "a model edit") -> None:
        """A model edit (refinement, part replacement, parts taken): a new undo step, whose
        shape follows the sketch (refine and take start from a shape that did: `current_shape`)."""
        self._commit(replace(self.doc, shape=shape, fresh=True), change)

    def require_shape(self) -> Shape:
        if self.doc.shape is None:
            raise SessionError("no_shape", "there is no shape yet: draw and generate first")
        return self.doc.shape

    def current_shape(self) -> Shape:
        """The shape, for an edit that starts from it alone (refine, take), which must follow
        the sketch: an edit of an older shape would leave the newer strokes out of it for good."""
        shape = self.require_shape()
        if not self.doc.fresh:
            raise SessionError("behind", "The shape does not show the newest strokes yet. Redraw parts remakes the "
                               "selected parts from the sketch; Generate remakes the whole shape.")
        return shape

    # ------------------------------------------------------------ participants

    def join(self, participant: str | None = None, name: str | None = None) -> Participant:
        """The participant `participant` back (a reconnection), or a new one."""
        if participant is not None:
            if participant not in self.participants:
                raise SessionError("unknown_participant", f"no participant {participant!r} in this session")
            p = self.participants[participant]
            if name:
                p.name = name
            return p
        n = len(self.participants)
        p = Participant(secrets.token_urlsafe(8), name or f"Guest {n + 1}", COLOURS[n % len(COLOURS)])
        self.participants[p.id] = p
        return p

    def require_selection(self, who: Participant) -> list[int]:
        self.require_shape()
        if not who.selection:
            raise SessionError("no_selection", "select one or more parts first")
        return sorted(who.selection)

    def select(self, who: Participant, parts: list[int], mode: str) -> None:
        shape = self.require_shape()
        unknown = sorted(set(parts) - set(shape.parts))
        if unknown:
            raise SessionError("unknown_part", f"the shape has no parts {unknown[:10]}; it has {shape.parts}")
        who.dropped.clear()   # the member chose anew
        if mode == "set":
            who.selection = set(parts)
        elif mode == "add":
            who.selection |= set(parts)
        else:
            who.selection -= set(parts)

    def require_unchanged(self, revision: int) -> None:
        """An operation computed from the document of `revision` applies only to that document."""
        if self.revision != revision:
            raise SessionError("stale", "the sketch changed while this ran; nothing was applied")

    def require_shown(self, revision: int | None) -> None:
        """Faces and lassos are picked on the mesh frame of `revision`: refused unless that
        frame shows the shape of now (a face id names a face of one mesh only)."""
        if revision is not None and not self.shape_since <= revision <= self.revision:
            raise SessionError("stale", "the shape changed before your pick arrived: pick again on the new one")

    def parts_of_faces(self, faces: list[int]) -> list[int]:
        shape = self.require_shape()
        if faces and faces[-1] >= len(shape.mesh.faces):
            raise SessionError("unknown_face", f"the mesh has {len(shape.mesh.faces)} faces, not {faces[-1] + 1}")
        return sorted(set(shape.mesh.face_part[faces].tolist()) - {-1})

    def summary(self, who: Participant | None = None) -> dict:
        """The state a member is sent: with the strokes being drawn (`drawing`), so that a
        member who joins or is sent the state meanwhile sees them too."""
        shape = self.doc.shape
        return {"session": self.token, "revision": self.revision, "live": self.live,
                "strokes": [s.as_json() for s in self.doc.strokes],
                "drawing": [{"id": i, "width": d.width, "points": rounded(np.concatenate(d.parts)).tolist()
                             if d.parts else []} for i, d in self.drawing.items()],
                "you": None if who is None else who.as_json(),
                "selection": [] if who is None else sorted(who.selection),
                "undo": len(self.undo_stack), "redo": len(self.redo_stack),
                "shape": None if shape is None else {"parts": shape.parts,
                                                      "presence": np.round(shape.presence, 4).tolist()},
                "fresh": self.doc.fresh}
