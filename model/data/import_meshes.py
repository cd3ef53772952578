"""`sens data import-meshes DIR`: real meshes (OBJ, PLY, GLB, ...) into the corpus format.

Each mesh is normalized to the canonical frame (centred on its bounding box, longest
side 1.8), its signed distance comes from the mesh itself (containment by winding
number for the sign), and it is sketched in the same styles as the procedural shapes.
Imported meshes carry no part labels: each is one `unlabelled` part, and the shape
decoder falls back to unsupervised Gaussians for them. A file that cannot be read, is
empty or is not watertight is reported and skipped; the others still import.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .build import CorpusConfig, build_entry, open_manifest, read_manifest, save_entry
from .surface import Mesh, decimate

F = np.float32
EXTENSIONS = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")


class MeshImportError(ValueError):
    """A mesh file that cannot become a corpus shape, with the reason."""


@dataclass
class ImportReport:
    imported: list[str]
    skipped: dict[str, str]  # file name -> reason


CANONICAL_SIDE = 1.8   # the longest side of a shape's box in the canonical frame


@dataclass(frozen=True)
class Frame:
    """Where a mesh was before it was brought to the canonical frame: canonical points are
    (point - centre) * scale."""
    centre: np.ndarray
    scale: float

    def back(self, points: np.ndarray) -> np.ndarray:
        """Canonical points where the mesh was."""
        return (points / self.scale + self.centre).astype(points.dtype)


def load_mesh(path: Path):
    """Read one file as a single watertight, outward-facing trimesh.Trimesh in the canonical frame."""
    return framed_mesh(path)[0]


def framed_mesh(path: Path):
    """`load_mesh`'s mesh and the Frame it was taken from."""
    import trimesh

    try:   # unprocessed first: processing drops NaN vertices, and the faces on them, unsaid
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except ImportError as exc:   # trimesh took the bytes for text it needs a package to decode
        raise MeshImportError("not a mesh file trimesh reads (OBJ, PLY, GLB, glTF, STL, OFF)") from exc
    except Exception as exc:  # trimesh raises many types for a broken file
        raise MeshImportError(f"cannot read mesh: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshImportError("the file holds no triangles")
    if not np.isfinite(loaded.vertices).all():
        raise MeshImportError("the mesh has non-finite vertex coordinates")
    mesh = trimesh.Trimesh(loaded.vertices, loaded.faces, process=True)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    if len(mesh.faces) == 0:
        raise MeshImportError("every triangle of the mesh is degenerate (no area)")
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    if not mesh.is_watertight:
        raise MeshImportError("the mesh is not watertight (open boundary or non-manifold edges); "
                              "inside and outside are undefined")
    trimesh.repair.fix_normals(mesh)
    lo, hi = mesh.bounds
    if float(np.max(hi - lo)) <= 0:
        raise MeshImportError("the mesh is flat or a single point")
    frame = Frame((lo + hi) / 2, CANONICAL_SIDE / float(np.max(hi - lo)))
    mesh.apply_translation(-frame.centre)
    mesh.apply_scale(frame.scale)
    if mesh.volume <= 0:
        mesh.invert()
    return mesh, frame


def import_meshes(src: Path, out: Path, config: CorpusConfig | None = None, category: str = "imported",
                  log=print) -> ImportReport:
    """Import every mesh file in `src` into the corpus folder `out` (resumable)."""
    config = config or CorpusConfig(counts={})
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise FileNotFoundError(f"{src} is not a folder")
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,40}", category):   # it names the shapes' files
        raise ValueError(f"a category is 1 to 40 letters, digits, _ or -, not {category!r}")
    (out / "shapes").mkdir(parents=True, exist_ok=True)
    done = {e["id"] for e in read_manifest(out)}
    report = ImportReport([], {})
    files = sorted(p for p in src.iterdir() if p.suffix.lower() in EXTENSIONS)
    with open_manifest(out) as manifest:
        for path in files:
            sid = f"{category}_{path.stem}"
            if sid in done:
                continue
            try:
                entry, arrays = import_one(path, sid, category, config)
            except MeshImportError as exc:
                report.skipped[path.name] = str(exc)
                log(f"skipped {path.name}: {exc}")
                continue
            save_entry(out, entry, arrays)
            manifest.write(json.dumps(entry) + "\n")
            manifest.flush()
            report.imported.append(sid)
    return report


def import_one(path: Path, sid: str, category: str, config: CorpusConfig) -> tuple[dict, dict]:
    import trimesh

    tm = load_mesh(path)
    verts, faces = np.asarray(tm.vertices, F), np.asarray(tm.faces, np.int32)
    if len(faces) > config.mesh_faces:
        verts, faces = decimate(verts, faces, config.mesh_faces)
    mesh = Mesh(verts, faces, np.zeros(len(faces), np.int16))
    query = trimesh.proximity.ProximityQuery(tm)

    def sdf(points):  # trimesh counts inside as positive
        return (-query.signed_distance(points)).astype(F)

    def part_of(points):
        return np.zeros(len(points), np.int64)

    rng = np.random.default_rng(_stable_seed(path.name))
    return build_entry(sid, category, None, "imported", ["unlabelled"], [0], mesh, sdf, part_of, config, rng)


def _stable_seed(name: str) -> int:
    """A seed from a file name that is the same in every process (unlike hash())."""
    import hashlib

    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")
