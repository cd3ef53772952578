"""Depth, normal and part-id maps of a triangle mesh from perspective cameras, on the CPU.

A z-buffer rasterizer in torch: every face is projected, the pixels of its screen
bounding box are tested with edge functions, and `scatter_reduce(amin)` on a key that
packs (depth, face index) keeps the nearest face per pixel. Faces are grouped by the
size of their bounding box so that a mesh of tens of thousands of faces at 256x256
costs tens of milliseconds. Works on any mesh: corpus shapes, decoded shapes, imports.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .surface import Mesh

F = np.float32


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at `target`. Angles in degrees; azimuth 0 looks at the
    object's front (camera on +z), positive azimuth turns the camera towards +x;
    elevation lifts it above the horizon."""
    azimuth: float = 30.0
    elevation: float = 20.0
    distance: float = 2.6
    fov: float = 40.0  # vertical field of view
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def eye(self) -> np.ndarray:
        az, el = np.deg2rad(self.azimuth), np.deg2rad(self.elevation)
        d = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)], F)
        return np.asarray(self.target, F) + self.distance * d

    def world_to_camera(self) -> np.ndarray:
        """(4, 4): world -> camera coordinates (x right, y up, looking down -z)."""
        eye, target = self.eye, np.asarray(self.target, F)
        forward = target - eye
        forward /= np.linalg.norm(forward)
        # looking straight down (or up), the image's up is the way the camera faces, as it is
        # just short of there (a fixed -z flipped a plan view from behind upside down)
        az = np.deg2rad(self.azimuth)
        facing = np.array([-np.sin(az), 0, -np.cos(az)], F)   # the camera's heading, level
        up = np.array([0, 1, 0], F) if abs(forward[1]) < 0.999 else -np.sign(forward[1]) * facing
        right = np.cross(forward, up)
        right /= np.linalg.norm(right)
        true_up = np.cross(right, forward)
        m = np.eye(4, dtype=F)
        m[:3, :3] = np.stack([right, true_up, -forward])
        m[:3, 3] = -m[:3, :3] @ eye
        return m


@dataclass
class Render:
    """Maps of one view, (H, W) each; depth is the distance along the view axis, inf off the shape."""
    depth: np.ndarray    # (H, W) float32
    normal: np.ndarray   # (H, W, 3) float32, camera space, unit, facing the camera; 0 off the shape
    part: np.ndarray     # (H, W) int16, part index of the visible face, -1 off the shape
    camera: Camera

    @property
    def mask(self) -> np.ndarray:
        return self.part >= 0


SIDES = (2, 4, 8, 16, 32, 64, 128, 256, 512, 4096)


def _size_bins(extent: torch.Tensor) -> list[tuple[int, int, torch.Tensor]]:
    """Faces grouped by the width and height of their pixel bounding box, each rounded up
    to one of SIDES: (width, height, face indices). Tight bins waste few pixel tests."""
    sides = torch.tensor(SIDES)
    bw = torch.bucketize(extent[:, 0] + 1, sides)  # a box spans extent + 1 pixel centres
    bh = torch.bucketize(extent[:, 1] + 1, sides)
    key = bw * len(SIDES) + bh
    bins = []
    for k in torch.unique(key).tolist():
        bins.append((SIDES[k // len(SIDES)], SIDES[k % len(SIDES)], torch.nonzero(key == k).flatten()))
    return bins


def render(mesh: Mesh, camera: Camera, size: int = 256, smooth: bool = True, two_sided: bool = False,
           window: tuple[float, float, float] | None = None) -> Render:
    """Rasterize `mesh` from `camera` at size x size pixels.

    `window` (x0, y0, side), in pixels of the full size x size view, renders only that
    square, magnified to size x size: a crisp close-up instead of an upscaled crop.
    Faces turned away from the camera are skipped unless `two_sided`: on a closed mesh
    (marching cubes gives one) they are always hidden, and skipping them halves the work."""
    with torch.no_grad():
        return _render(mesh, camera, size, smooth, two_sided, window)


def _intrinsics(camera: Camera, size: int, window) -> tuple[float, float, float]:
    """(focal length, principal point x, y) in pixels of the size x size view, or of its `window`
    (x0, y0, side) magnified to size x size."""
    focal = 0.5 * size / np.tan(np.deg2rad(camera.fov) / 2)
    cx, cy = size / 2, size / 2  # principal point, continuous pixel coordinates
    if window is not None:
        x0, y0, side = window
        zoom = size / side
        focal, cx, cy = focal * zoom, (cx - x0) * zoom, (cy - y0) * zoom
    return focal, cx, cy


def _pixels(cam: torch.Tensor, focal: float, cx: float, cy: float) -> torch.Tensor:
    """Camera coordinates (N, 3) -> pixel coordinates (N, 2), x right and y down."""
    zc = (-cam[:, 2]).clamp_min(1e-4)
    return torch.stack([cx + focal * cam[:, 0] / zc - 0.5, cy - focal * cam[:, 1] / zc - 0.5], -1)


def project(points: np.ndarray, camera: Camera, size: int = 256, window=None) -> np.ndarray:
    """World points (N, 3) -> their pixels (N, 2) in the view that `render` draws (x right, y down)."""
    view = torch.from_numpy(camera.world_to_camera())
    cam = torch.from_numpy(np.ascontiguousarray(points, F)) @ view[:3, :3].T + view[:3, 3]
    return _pixels(cam, *_intrinsics(camera, size, window)).numpy()


def _render(mesh: Mesh, camera: Camera, size: int, smooth: bool, two_sided: bool, window) -> Render:
    H = W = size
    view = torch.from_numpy(camera.world_to_camera())
    verts = torch.from_numpy(np.ascontiguousarray(mesh.vertices, F))
    cam = verts @ view[:3, :3].T + view[:3, 3]
    z = -cam[:, 2]  # positive in front of the camera
    focal, cx, cy = _intrinsics(camera, size, window)
    px = _pixels(cam, focal, cx, cy)

    faces = torch.from_numpy(mesh.faces.astype(np.int64))
    keep = (z[faces] > 1e-3).all(1)
    tri = px[faces]                                   # (F, 3, 2)
    if not two_sided:  # counter-clockwise seen from outside = clockwise in y-down pixels
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        keep &= e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    lo = tri.min(1).values.floor()
    hi = tri.max(1).values.ceil()
    keep &= (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < W) & (lo[:, 1] < H)
    face_ids = torch.nonzero(keep).flatten()
    extent = (hi - lo)[face_ids].clamp(0, 4095)

    depth_scale = float(2 ** 36) / max(float(z.max()) * 1.01, 1e-3)
    zbuf = torch.full((H * W,), torch.iinfo(torch.int64).max, dtype=torch.int64)
    for bw, bh, sel in _size_bins(extent):
        for chunk in torch.split(face_ids[sel], max(1, 2_000_000 // (bw * bh))):
            _raster_chunk(chunk, tri, lo, z, faces, bw, bh, H, W, depth_scale, zbuf)

    hit = zbuf != torch.iinfo(torch.int64).max
    face_of = torch.full((H * W,), -1, dtype=torch.int64)
    face_of[hit] = zbuf[hit] & ((1 << 24) - 1)
    depth = torch.full((H * W,), float("inf"))
    part = torch.full((H * W,), -1, dtype=torch.int16)
    normal = torch.zeros((H * W, 3))
    if hit.any():
        fh = face_of[hit]
        pix = torch.nonzero(hit).flatten()
        p = torch.stack([(pix % W).float(), (pix // W).float()], -1)
        bary = _barycentric(tri[fh], p)
        inv_z = (bary / z[faces[fh]]).sum(1)           # 1/z is affine in screen space
        depth[hit] = 1.0 / inv_z
        part[hit] = torch.from_numpy(mesh.face_part.astype(np.int16))[fh]
        if smooth:
            vn = torch.from_numpy(mesh.vertex_normals()) @ view[:3, :3].T
            w = bary / z[faces[fh]] / inv_z[:, None]     # perspective-correct weights
            n = (vn[faces[fh]] * w[:, :, None]).sum(1)
        else:
            v = cam[faces[fh]]
            n = torch.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], dim=1)
        n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)
        # show the side that faces the camera (thin or open surfaces are seen from both sides)
        point = torch.stack([(p[:, 0] + 0.5 - cx) / focal, -(p[:, 1] + 0.5 - cy) / focal, -torch.ones(len(p))], -1)
        n = torch.where(((n * point).sum(1) > 0)[:, None], -n, n)
        normal[hit] = n
    return Render(depth.reshape(H, W).numpy(), normal.reshape(H, W, 3).numpy(),
                  part.reshape(H, W).numpy(), camera)


def _barycentric(tri: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Screen-space barycentric coordinates (N, 3) of points p (N, 2) in triangles tri (N, 3, 2)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = torch.where(den.abs() < 1e-12, torch.full_like(den, 1e-12), den)
    wb = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    wc = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    return torch.stack([1 - wb - wc, wb, wc], -1)


def _raster_chunk(f, tri, lo, z, faces, bw, bh, H, W, depth_scale, zbuf):
    """Test the bw x bh pixels of each face's box; write (depth, face) keys to zbuf."""
    px = lo[f, 0, None] + torch.arange(bw, dtype=torch.float32).repeat(bh)[None]            # (n, bw * bh)
    py = lo[f, 1, None] + torch.arange(bh, dtype=torch.float32).repeat_interleave(bw)[None]
    t = tri[f]
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    # barycentric weights of b and c are affine in (x, y): w = gx * x + gy * y + g0
    v0, v1 = b - a, c - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = torch.where(den.abs() < 1e-12, torch.full_like(den, 1e-12), den)
    dx, dy = px - a[:, 0, None], py - a[:, 1, None]
    wb = (dx * v1[:, 1, None] - v1[:, 0, None] * dy) / den[:, None]
    wc = (v0[:, 0, None] * dy - dx * v0[:, 1, None]) / den[:, None]
    wa = 1 - wb - wc
    inside = (wa >= -1e-6) & (wb >= -1e-6) & (wc >= -1e-6) & (px >= 0) & (px < W) & (py >= 0) & (py < H)
    if not inside.any():
        return
    row, _ = torch.nonzero(inside, as_tuple=True)
    zf = z[faces[f]]                                    # (n, 3)
    inv_z = wa[inside] / zf[row, 0] + wb[inside] / zf[row, 1] + wc[inside] / zf[row, 2]
    key = (depth_scale / inv_z).long().clamp(0, 2 ** 38) << 24 | f[row]
    pix = (py[inside] * W + px[inside]).long()
    zbuf.scatter_reduce_(0, pix, key, reduce="amin")

