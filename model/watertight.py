"""Decimated meshes made watertight again.

Decimation (`simplify`, edge collapses) does not keep the topology everywhere, so where it
closes a thin gap (between a chair's seat and a stretcher under it, across a thin leg) it
leaves fins and sheets that touch along an edge or at a vertex: still closed, but not
manifold, which trimesh and 3D printers read as "not watertight". `split_pinches` parts them;
`decimate_closed` is the decimation the mesher uses for shapes that leave the app.
"""
from __future__ import annotations

import numpy as np

from .data.surface import F, Mesh, simplify


# how far `split_pinches` moves a pinch's copies apart: a hundredth of the 129-grid's step
PINCH_GAP = 1e-4


def decimate_closed(verts: np.ndarray, faces: np.ndarray, max_faces: int, tries: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """`simplify`, then `split_pinches`, so that a closed mesh stays watertight. Where sheets
    touch all around both ends of an edge, splitting cannot part them; such a mesh is decimated
    again, to 5 % fewer faces each time (its pinches fall elsewhere); so is one that the
    splits took past `max_faces`. The last try is kept whatever it is."""
    for i in range(tries):
        small, triangles = split_pinches(*simplify(verts, faces, int(max_faces * 0.95 ** i)))
        if is_closed(triangles) and len(triangles) <= max_faces:
            break
    return small, triangles


def is_closed(faces: np.ndarray) -> bool:
    """Whether every edge of the mesh has exactly two faces (trimesh's "watertight")."""
    return bool(len(faces)) and bool((np.diff(_edge_runs(faces)[1]) == 2).all())


def split_pinches(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed mesh whose sheets touch, made manifold so that it is watertight. Where quadric
    decimation closes a thin gap it leaves fins (a face and its reverse, which enclose nothing)
    and sheets that share an edge (four faces on it) or a vertex. The fins go. Around a shared
    edge, each face is paired with its neighbour across the solid (`_pairs_across_solid`), as
    the two faces of an ordinary edge are; the corners that paired faces join at each end make
    one vertex, so each sheet gets its own copies of the shared vertices. Where the sheets
    still meet all round both ends of an edge (a thin neck squeezed to a line), each pair of
    faces gets a vertex of its own in the middle of the edge instead (`split_shared_edges`).
    New vertices move PINCH_GAP into their own solid (against their normal), so that a reader
    that merges vertices by position, as STL's must, keeps them apart. The faces keep their
    order; an edge's split adds faces at the end."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = faces[_without_fins(faces)]
    corners = np.arange(3 * len(faces))
    start, end = corners, corners.reshape(-1, 3)[:, [1, 2, 0]].reshape(-1)   # a face's edges, corner to corner
    vertex = faces.reshape(-1)
    one, two = _edge_pairs(verts, faces)
    same = vertex[one] == vertex[two]                          # the faces run the edge the same way
    rows = np.r_[start[one], end[one]]
    cols = np.r_[np.where(same, start[two], end[two]), np.where(same, end[two], start[two])]
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(len(corners),) * 2)
    count, label = connected_components(graph, directed=False)
    if count == len(np.unique(vertex)):
        return split_shared_edges(verts, faces)               # every vertex is one fan already
    owner = np.zeros(count, np.int64)
    owner[label] = vertex                                      # the vertex each new vertex copies
    split = Mesh(verts[owner], label.reshape(-1, 3).astype(np.int32), np.zeros(len(faces), np.int16))
    shared = np.bincount(owner, minlength=len(verts))[owner] > 1
    split.vertices[shared] -= PINCH_GAP * split.vertex_normals()[shared]
    return split_shared_edges(split.vertices, split.faces)


def _edge_runs(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every face edge (row 3 x face + its first corner) sorted by the edge it lies on, and the
    start of each edge's run in that order (with the end appended)."""
    vertex = faces.reshape(-1).astype(np.int64)
    other = faces[:, [1, 2, 0]].reshape(-1).astype(np.int64)
    key = np.minimum(vertex, other) * (int(faces.max(initial=0)) + 1) + np.maximum(vertex, other)
    order = np.argsort(key, kind="stable")
    return order, np.flatnonzero(np.r_[True, key[order][1:] != key[order][:-1], True])


def _edge_pairs(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The face edges that meet as the two sides of one edge: those of the edges of two faces,
    and the pairs across the solid of the edges of more."""
    order, runs = _edge_runs(faces)
    twos = runs[:-1][np.diff(runs) == 2]
    pairs = [np.stack([order[twos], order[twos + 1]], 1)]
    pairs += [_pairs_across_solid(verts, faces, edge) for edge in _shared_edges(order, runs)]   # rare: a loop will do
    pairs = np.concatenate(pairs)
    return pairs[:, 0], pairs[:, 1]


def split_shared_edges(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each edge of more than two faces split in the middle, with a vertex of its own for each
    pair of faces across the solid: a face (p, q, c) on the edge pq becomes (p, m, c), in its
    row, and (m, q, c), appended. A face on two such edges is split at one per pass, and the
    passes go on while they split something."""
    while (split := _split_once(verts, faces)) is not None:
        verts, faces = split
    return verts, faces


def _shared_edges(order: np.ndarray, runs: np.ndarray) -> list[np.ndarray]:
    """The face edge rows of each edge of more than two faces, from `_edge_runs`."""
    return [order[runs[i]:runs[i + 1]] for i in np.flatnonzero(np.diff(runs) > 2)]


def _split_once(verts, faces) -> tuple[np.ndarray, np.ndarray] | None:
    """One pass of `split_shared_edges`; None when it split nothing."""
    # the faces a split touches are not looked at again in the pass, so every edge and pair
    # below has the vertices it had in `faces`
    shared = _shared_edges(*_edge_runs(faces))
    faces, middles, added, touched = faces.copy(), [], [], set()
    for edge in shared:
        if touched & set(edge // 3):                      # a face on two such edges: the next pass
            continue
        touched |= set(edge // 3)
        for pair in _pairs_across_solid(verts, faces, edge):
            face, corner = pair // 3, pair % 3
            tri = faces[face]
            p, q = tri[0, corner[0]], tri[0, (corner[0] + 1) % 3]
            normal = _face_normals(verts, tri).sum(0)
            middles.append((verts[p].astype(np.float64) + verts[q]) / 2 - PINCH_GAP * _unit(normal))
            m = len(verts) + len(middles) - 1
            for f, c in zip(face, corner):
                row = np.roll(faces[f], -c)                    # (p, q, c) or (q, p, c), as the face runs
                faces[f] = [row[0], m, row[2]]
                added.append([m, row[1], row[2]])
    if not added:
        return None
    return (np.concatenate([verts, np.asarray(middles, F).reshape(-1, 3)]).astype(F),
            np.concatenate([faces, np.asarray(added, np.int32)]))


def _face_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = verts[faces].astype(np.float64)
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _pairs_across_solid(verts: np.ndarray, faces: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(k/2, 2) of `edges` (face edge rows, 3 x face + its first corner) that all lie on one
    edge of 2k faces: each face and the next around the edge, where the wedge between them is
    inside the solid (the faces' normals point out of it). Where they do not alternate in and
    out, as they must where the surface does not pass through itself, the decimated surface
    crosses itself by the edge: then each face is paired with a neighbour around the edge that
    runs it the other way (`_pairs_of_opposite_runs`). Empty where the faces do not run the edge
    as often one way as the other (not a consistently oriented surface)."""
    face, first = edges // 3, edges % 3
    tri = verts[faces[face]].astype(np.float64)                # (n, 3 corners, 3)
    n = len(edges)
    p = tri[np.arange(n), first][0]                            # the edge, as the first face runs it
    axis = tri[np.arange(n), (first + 1) % 3][0] - p
    axis /= max(np.linalg.norm(axis), 1e-12)
    out = tri[np.arange(n), (first + 2) % 3] - p               # each face's third corner, off the edge
    out -= np.outer(out @ axis, axis)
    u = out[0] / max(np.linalg.norm(out[0]), 1e-12)
    order = np.argsort(np.arctan2(out @ np.cross(axis, u), out @ u))
    normal = _face_normals(verts, faces[face])
    inside_after = np.einsum("ij,ij->i", normal, np.cross(axis, out))[order] < 0   # the wedge turning on is solid
    if n % 2:
        return np.zeros((0, 2), np.int64)
    if not (inside_after[::2].all() and not inside_after[1::2].any()
            or inside_after[1::2].all() and not inside_after[::2].any()):
        forward = faces[face, first] == faces[face[0], first[0]]   # runs the edge as the first face does
        return _pairs_of_opposite_runs(edges[order], forward[order])
    order = np.roll(order, -int(not inside_after[0]))          # start at a face with solid after it
    return edges[order].reshape(-1, 2)


def _pairs_of_opposite_runs(edges: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """`edges` (face edge rows of one edge, in angle order around it) in pairs of a face that
    runs the edge forward and one that runs it back, neighbours in that order (taken round
    and round, each pair out of the ring once made); empty unless as many run it each way."""
    if 2 * int(forward.sum()) != len(edges):
        return np.zeros((0, 2), np.int64)
    ring, pairs = list(range(len(edges))), []
    while ring:
        j = next(j for j in range(len(ring)) if forward[ring[j]] != forward[ring[(j + 1) % len(ring)]])
        a, b = ring[j], ring[(j + 1) % len(ring)]
        pairs.append((edges[a], edges[b]))
        ring = [k for k in ring if k not in (a, b)]
    return np.array(pairs, np.int64)


def _without_fins(faces: np.ndarray) -> np.ndarray:
    """The rows of `faces` left when each face and a reverse of it (the same three vertices,
    the other way round) go together, as many pairs as there are."""
    n = np.int64(faces.max(initial=0)) + 1
    lowest = np.argmin(faces, axis=1)
    rolled = np.take_along_axis(faces, (lowest[:, None] + np.arange(3)) % 3, axis=1).astype(np.int64)   # lowest id first
    turn = (rolled[:, 1] < rolled[:, 2]).astype(np.int64)    # which way round
    key = (rolled[:, 0] * n + rolled[:, 1:].min(1)) * n + rolled[:, 1:].max(1)
    kind, opposite = 2 * key + turn, 2 * key + 1 - turn
    kinds, counts = np.unique(kind, return_counts=True)
    rank = np.empty(len(faces), np.int64)                    # each face's place among its kind
    rank[np.argsort(kind, kind="stable")] = np.arange(len(faces)) - np.repeat(np.cumsum(counts) - counts, counts)
    at = np.minimum(np.searchsorted(kinds, opposite), len(kinds) - 1)
    reverses = np.where(kinds[at] == opposite, counts[at], 0)
    return np.flatnonzero(rank >= reverses)
