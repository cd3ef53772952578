"""The six sketch styles of the corpus (the paper's five and our "stick"), a later one
("see_through", added to a built corpus by `sens data add-style`), the one sketch
normalization, and augmentation.

Images are uint8 (H, W): 255 is paper, 0 is ink. Strokes are polylines (K, 2) in pixel
coordinates (x right, y down). Every style takes a `Render` (depth, normals, part ids of
one view) but "partial" and "see_through", which render the mesh's parts again; `outline`
is also what the app uses to put a decoded shape back on the canvas.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np

from .render import Render

F = np.float32
STYLES = ("shaded", "outline", "partial", "abstract", "freehand", "stick")
# styles that came after the corpus of record: a corpus gets them with `sens data add-style`
LATER_STYLES = ("see_through",)
SIZE = 256
MARGIN = 0.06  # fraction of the normalized image left empty on each side


# ---------------------------------------------------------------- normalization

@dataclass(frozen=True)
class Box:
    """A square window of a source image: top-left corner and side, in pixels."""
    x0: float
    y0: float
    side: float

    def points(self, pts: np.ndarray, size: int = SIZE) -> np.ndarray:
        """Source pixel coordinates (K, 2) -> normalized image coordinates."""
        return (np.asarray(pts, F) - [self.x0, self.y0]) * (size / self.side)


def ink_box(ink: np.ndarray, margin: float = MARGIN) -> Box:
    """The square, centred on the ink's bounding box, that holds it with `margin` to spare.

    `ink` is a bool mask (H, W) of what is drawn (or the shape's silhouette)."""
    ys, xs = np.nonzero(ink)
    if len(xs) == 0:
        raise ValueError("the sketch is blank: there is no ink to normalize")
    return square_box(xs.min(), xs.max() + 1, ys.min(), ys.max() + 1, margin)


def square_box(x0: float, x1: float, y0: float, y1: float, margin: float = MARGIN) -> Box:
    """The square centred on the box [x0, x1) x [y0, y1) that holds it with `margin` to spare."""
    side = max(x1 - x0, y1 - y0, 1) / (1 - 2 * margin)
    return Box(float((x0 + x1 - side) / 2), float((y0 + y1 - side) / 2), float(side))


def normalize(image: np.ndarray, box: Box | None = None, size: int = SIZE) -> np.ndarray:
    """Centre the sketch, crop its empty border, pad to a square and resize to size x size.

    `image` is grayscale uint8 (dark ink on light paper) of any size, or RGB(A); `box`
    (by default the ink's) lets a partial sketch share the window of its full sketch."""
    image = to_gray(image)
    if box is None:
        box = ink_box(image < 200)
    s = size / box.side
    warp = np.array([[s, 0, -box.x0 * s], [0, s, -box.y0 * s]], F)
    flags = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    return cv2.warpAffine(image, warp, (size, size), flags=flags, borderValue=255)


# strokes that would be thinner than THIN_STROKE pixels at SIZE (ink below 200, as
# `stroke_width` measures them) are drawn STROKE wide before a sketch is normalized: the
# corpus's line styles measure 2-4 pixels there, and a drawing in 1-pixel lines at 768 pixels
# would otherwise reach the network as a faint third of a pixel (docs/eval_sketch.md, "Thin lines")
THIN_STROKE, STROKE = 1.5, 3.0


def stroke_width(ink: np.ndarray) -> float:
    """Mean width in pixels of the strokes of a bool ink mask: its area over the length of
    its skeleton (a filled region measures wide, as it should: it needs no thickening)."""
    mask = ink.astype(np.uint8) * 255
    length = int(np.count_nonzero(cv2.ximgproc.thinning(mask)))
    return float(np.count_nonzero(mask)) / max(length, 1)


def stroke_width_floor(ink: np.ndarray) -> float:
    """A floor of `stroke_width` for line drawings, without thinning (which takes most of
    `prepare`'s time): the ink's area over half its boundary, the ink-paper edges between
    4-neighbours. A stroke w pixels wide at angle a to the axes has 2 (|cos a| + |sin a|)
    boundary edges per pixel of its length and max(|cos a|, |sin a|) skeleton pixels, so this
    reads w / (|cos a| + |sin a|) where `stroke_width` reads w / max(|cos a|, |sin a|): the
    same along the axes, 0.71 of it at 45 degrees."""
    ink = np.pad(ink, 1)
    edges = np.count_nonzero(ink[:, 1:] != ink[:, :-1]) + np.count_nonzero(ink[1:] != ink[:-1])
    return 2.0 * np.count_nonzero(ink) / max(edges, 1)


def _ink_crop(ink: np.ndarray, size: int) -> tuple[np.ndarray, float]:
    """(the part of a bool ink mask inside its normalization window, the window's scale to
    size x size); raises on a blank page. The window holds all the ink, so widths measured
    on the crop are the page's; a smaller image to thin is faster."""
    box = ink_box(ink)
    x0, y0 = max(int(box.x0), 0), max(int(box.y0), 0)
    return ink[y0:int(box.y0 + box.side) + 1, x0:int(box.x0 + box.side) + 1], size / box.side


def normalized_stroke_width(ink: np.ndarray, size: int = SIZE) -> tuple[float, float]:
    """(mean stroke width once the sketch is normalized to size x size, that scale) of a
    bool ink mask; raises on a blank page."""
    crop, scale = _ink_crop(ink, size)
    return stroke_width(crop) * scale, scale


def even_strokes(image: np.ndarray, size: int = SIZE) -> np.ndarray:
    """A grayscale sketch whose strokes would be thinner than THIN_STROKE once normalized to
    size x size, with every stroke grown to about STROKE there (each pixel takes the darkest
    ink around it, so a stroke keeps its own darkness); any other sketch as it is. Strokes
    whose `stroke_width_floor` is wide enough already are not thinned to be measured."""
    crop, scale = _ink_crop(image < 200, size)
    if stroke_width_floor(crop) * scale >= THIN_STROKE:
        return image
    width = stroke_width(crop) * scale
    grow = int(round((STROKE - width) / scale))
    if width >= THIN_STROKE or grow < 1:
        return image
    return cv2.erode(image, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (grow + 1, grow + 1)))


def prepare(image: np.ndarray, size: int = SIZE) -> np.ndarray:
    """Any sketch image -> what the sketch network sees, uint8 grayscale (size, size): paper
    brought to white, strokes that would be too thin grown, the ink centred and scaled into the
    window. Inference does this to every input, so a half-drawn chair fills the window; training
    with SketchTrainConfig.reframe does it to the augmented corpus sketches it names (the partial
    ones, or every one), whose partial sketches otherwise keep their full sketch's window.
    Raises on a blank page."""
    return normalize(even_strokes(darken_faint_ink(drop_frame(level_paper(to_gray(image))), size), size), size=size)


SMALLEST_PAGE = 32   # pixels on a page's longer side below which no drawing fits
MOST_INK = 0.6       # share of the framed window a line drawing's ink stays under (the test sketches: 1-6 %)


def doubts(image: np.ndarray) -> list[str]:
    """What makes a page unlikely to be a drawing (a tiny image, a page of noise), in words;
    the network gives such a page a shape all the same, a guess."""
    said = []
    if max(image.shape[:2]) < SMALLEST_PAGE:
        said.append(f"the image is only {image.shape[1]} x {image.shape[0]} pixels, too small to hold a drawing; "
                    "the shape is a guess")
    try:
        ink = float((prepare(image) < 128).mean())
    except ValueError:   # a blank or dark page: inference says so
        return said
    if ink > MOST_INK:
        said.append(f"ink covers {ink:.0%} of the drawing's window, where a line drawing covers a few per cent "
                    "(a photo, or noise?); the shape is a guess")
    return said


def level_paper(image: np.ndarray, inverted: bool = False) -> np.ndarray:
    """A grayscale sketch with its paper brought to white: a photo or scan on gray or tinted
    paper, or lit unevenly (a phone's shadow, darker corners), reads like the corpus's white
    page, each stroke as dark against it as it was against the paper under it. The paper's
    grain, within 10 % of it, turns white too. White paper comes back as it is. Light strokes
    on a dark page (a blackboard, a drawing exported inverted) are turned dark on light; a
    dark page without them is an error (`inverted`: the page is already the inverse of one)."""
    paper = paper_level(image)
    if np.min(paper) >= 250:
        # white paper, also under a drawing that fills most of the page; but a page dark to
        # its edges and mostly dark is a dark one, however many tiles bold light lines whiten
        # (the edge first: it is a fiftieth of the page, and the app's every sketch comes here)
        if np.median(page_edge(image)) >= 64 or np.median(image) >= 64:
            return image
    elif min(np.median(paper), np.median(image)) >= 64:   # the paper, and most of the page, light
        return np.clip(image.astype(F) * (255.0 / (0.9 * paper)), 0, 255).astype(np.uint8)
    if inverted or np.percentile(image, 99.5) < 128:
        raise ValueError("the page is dark: draw dark strokes on light paper")
    return level_paper(255 - image, inverted=True)


def page_edge(image: np.ndarray) -> np.ndarray:
    """The pixels of a page's outer 2 % on each side, where the paper shows round a drawing."""
    m = max(1, min(image.shape[:2]) // 50)
    return np.concatenate([image[:m].ravel(), image[-m:].ravel(), image[m:-m, :m].ravel(), image[m:-m, -m:].ravel()])


PAPER_TILES = 16   # the page's brightness is measured on a PAPER_TILES x PAPER_TILES grid of tiles
# a page with white paper (half a tile at 250 or more) under this share of its tiles is white:
# the corpus's sketches have it under 35 % or more (shaded renders, which fill tiles; line
# styles 77 % or more), so they, like every page the app draws, come through as they are
WHITE_TILES = 0.25


def paper_level(image: np.ndarray) -> float | np.ndarray:
    """The paper's brightness under every pixel of a grayscale page: one level (a float) for an
    evenly lit page, else (H, W) float.

    A tile's paper is its 90th percentile (strokes cover less of a tile than that). A page white
    (half a tile at 250 or more) under WHITE_TILES of its tiles or more is white paper (the corpus, the
    app, a scan): 255. Otherwise the paper is what light reaches from the brightest tile through
    neighbours that are at most 15 % darker each (a vignette, a soft shadow, light from one
    side); a tile behind a sharper step is filled with ink (a shaded or filled region) and takes
    the paper around it. The tiles' levels are interpolated between tile centres. A page whose
    paper varies by under 10 % is evenly lit: its 95th percentile, as for gray or tinted paper."""
    h, w = image.shape
    ty, tx = min(PAPER_TILES, h), min(PAPER_TILES, w)
    tiles = image[:h // ty * ty, :w // tx * tx].reshape(ty, h // ty, tx, w // tx).swapaxes(1, 2).reshape(ty, tx, -1)
    if ((tiles >= 250).mean(-1) >= 0.5).mean() >= WHITE_TILES:
        return 255.0
    levels = np.percentile(tiles, 90, axis=-1).astype(F)
    lit = np.zeros(levels.shape, bool)
    todo = [np.unravel_index(levels.argmax(), levels.shape)]
    lit[todo[0]] = True
    while todo:
        i, j = todo.pop()
        for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
            if 0 <= a < ty and 0 <= b < tx and not lit[a, b] and levels[a, b] >= 0.85 * levels[i, j]:
                lit[a, b] = True
                todo.append((a, b))
    grid = levels if lit.all() else cv2.inpaint(levels.round().astype(np.uint8), (~lit).astype(np.uint8), 2,
                                                    cv2.INPAINT_TELEA).astype(F)
    if grid.min() >= 0.9 * grid.max():
        return float(np.percentile(image, 95))
    rows = _between_centres(grid, w)                     # (ty, w)
    return np.clip(_between_centres(rows.T, h).T, 1.0, 255.0)


def _between_centres(values: np.ndarray, n: int) -> np.ndarray:
    """(..., k) values at the centres of k equal tiles of n pixels -> (..., n) at every pixel,
    linear between centres and carried on past the outer ones (light keeps falling off there)."""
    k = values.shape[-1]
    if k == 1:
        return np.repeat(values, n, -1)
    x = (np.arange(n) + 0.5) * k / n - 0.5             # each pixel in tile-centre units
    i = np.clip(np.floor(x).astype(int), 0, k - 2)
    t = (x - i).astype(F)
    return values[..., i] * (1 - t) + values[..., i + 1] * t


def drop_frame(image: np.ndarray) -> np.ndarray:
    """A sketch drawn in a frame (a border line around the page, as scans and exported
    drawings may have) without it: a connected stroke that spans 90 % of the page both ways
    with nearly all its ink (90 %) within 3 % of the page from its own edges. A page whose
    ink keeps away from any of its edges (every page the app draws, every corpus sketch) has
    no frame to look for."""
    ink = image < 200
    h, w = ink.shape
    mh, mw = max(1, h // 20), max(1, w // 20)
    if not (ink[:mh].any() and ink[-mh:].any() and ink[:, :mw].any() and ink[:, -mw:].any()):
        return image
    count, labels, stats, _ = cv2.connectedComponentsWithStats(ink.astype(np.uint8), connectivity=8)
    band = max(2, round(0.03 * max(h, w)))
    out = image
    for i in range(1, count):
        x, y, bw, bh, area = stats[i]
        if bw < 0.9 * w or bh < 0.9 * h:
            continue
        inner = np.count_nonzero(labels[y + band:y + bh - band, x + band:x + bw - band] == i)
        if inner <= 0.1 * area:
            out = out.copy() if out is image else out
            out[labels == i] = 255
    return out


# lines whose darkest ink (the 5th percentile of what is darker than the paper) is lighter than
# this are darkened until it is black: a pencil drawing reaches the network as dark as the
# corpus's lines. The corpus's own sketches lie below it (outline, stick, abstract and partial
# at 0, freehand up to 98), but for shaded renders (up to 147), whose strokes are fills, not lines
FAINT_INK = 100


def darken_faint_ink(image: np.ndarray, size: int = SIZE) -> np.ndarray:
    """A line drawing in faint strokes (pencil, a light pen) on white, with its ink stretched
    so that the darkest stroke is black and the paper stays white; any other sketch as it is
    (strokes wider than 2 STROKE once normalized to size x size are fills, as in shading)."""
    ink = image < 230
    # the darkest 5 % of the ink at FAINT_INK or darker, counted (a sort costs the app's every sketch)
    if np.count_nonzero(image <= FAINT_INK) >= 0.05 * np.count_nonzero(ink):
        return image
    if normalized_stroke_width(ink, size)[0] > 2 * STROKE:
        return image
    darkest = float(np.percentile(image[ink], 5))
    return np.clip(255.0 - (255.0 - image.astype(F)) * (255.0 / (255.0 - darkest)), 0, 255).astype(np.uint8)


MAX_IMAGE_PIXELS = 40 * 10 ** 6   # a photo of a drawing: 40 megapixels is a big phone's


def read_image(data: bytes, limit: int = MAX_IMAGE_PIXELS) -> np.ndarray | None:
    """The bytes of an image file from outside (a user's file, an upload) as `decode_image`
    gives them; None if they are not an image. A page of more than `limit` pixels raises
    ValueError saying so: refused from its header before a pixel is decoded where the header
    can be read (a few hundred kilobytes may hold a billion blank pixels), after otherwise."""
    def refuse(width: int, height: int) -> None:
        if width * height > limit:
            raise ValueError(f"the image has {width} x {height} pixels; at most {limit // 10 ** 6} million are read")

    if (header := image_size(data)) is not None:
        refuse(*header)
    image = decode_image(data)
    if image is not None:
        refuse(image.shape[1], image.shape[0])
    return image


def write_image(path, image: np.ndarray) -> None:
    """Write a gray or BGR image (OpenCV's order) to `path`, its format from the suffix;
    OSError if it could not be written (cv2.imwrite only returns False)."""
    try:
        written = cv2.imwrite(str(path), image)
    except cv2.error:   # a suffix no encoder takes
        written = False
    if not written:
        raise OSError(f"could not write {path}")


def decode_image(data: bytes) -> np.ndarray | None:
    """The bytes of an image file (PNG, JPEG, WebP...) -> gray, RGB or RGBA as stored, in any
    bit depth (what `to_gray` takes); None if they are not an image OpenCV reads."""
    if not data:
        return None
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:   # past OpenCV's own pixel limit, for a format whose header we do not read
        return None
    if image is not None and image.ndim == 3:   # OpenCV's channel order is BGR(A)
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA if image.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return image


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of a PNG, JPEG or WebP file from its header, without decoding a pixel
    (a few hundred kilobytes may hold a blank page of a billion pixels); None for any other
    bytes, or a header cut short."""
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
            return struct.unpack(">II", data[16:24])
        if data[:3] == b"\xff\xd8\xff":
            at = 2
            while at + 9 <= len(data):
                if data[at] != 0xFF:
                    return None
                if data[at + 1] == 0xFF:   # a fill byte before the marker
                    at += 1
                    continue
                marker, length = data[at + 1], struct.unpack(">H", data[at + 2:at + 4])[0]
                if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):   # a start of frame
                    height, width = struct.unpack(">HH", data[at + 5:at + 9])
                    return width, height
                at += 2 + length
            return None
        if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
            chunk = data[12:16]
            if chunk == b"VP8 ":
                w, h = struct.unpack("<HH", data[26:30])
                return w & 0x3FFF, h & 0x3FFF
            if chunk == b"VP8L":
                bits = int.from_bytes(data[21:25], "little")
                return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
            if chunk == b"VP8X":
                return int.from_bytes(data[24:27], "little") + 1, int.from_bytes(data[27:30], "little") + 1
    except (IndexError, struct.error):
        return None
    return None


def to_gray(image: np.ndarray) -> np.ndarray:
    """uint8 grayscale (H, W) from gray, RGB or RGBA (transparent pixels become paper), of 8 or
    16 bits per channel, or float (0 to 1, as image tools write it, or 0 to 255)."""
    image = np.asarray(image)
    if image.dtype == np.uint16:
        image = np.round(image / 257.0)
    elif image.dtype.kind == "f":
        image = np.nan_to_num(image, nan=1.0, posinf=1.0, neginf=0.0)   # a hole in the page is paper
        image = image * 255.0 if image.max(initial=0) <= 1.0 else image
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    if image.ndim == 2:
        return image
    if image.shape[2] == 4:
        alpha = image[..., 3:4].astype(F) / 255
        rgb = image[..., :3].astype(F) * alpha + 255 * (1 - alpha)
        image = rgb.astype(np.uint8)
    return cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY)


# ---------------------------------------------------------------- styles

def shaded(r: Render, light=(-0.4, 0.6, 0.7)) -> np.ndarray:
    """(i) Volumetric render: Lambert shading with a soft ambient term, dark silhouette edge."""
    l = np.asarray(light, F)
    l /= np.linalg.norm(l)
    lambert = np.clip(r.normal @ l, 0, 1)
    rim = np.clip(r.normal[..., 2], 0, 1) ** 0.3  # darker where the surface turns away
    value = 40 + 200 * (0.25 + 0.75 * lambert) * rim
    return np.where(r.mask, value, 255).astype(np.uint8)


def outline_edges(r: Render, sigma: float = 1.2, low: float = 12, high: float = 30,
                  crease_deg: float | None = 50.0) -> np.ndarray:
    """Edge map (H, W) bool of a view: Gaussian-blurred depth -> Canny, the paper's outline,
    plus creases where the normal turns by more than `crease_deg` between neighbours."""
    d = r.depth
    mask = r.mask
    if not mask.any():
        return np.zeros(mask.shape, bool)
    near, far = float(d[mask].min()), float(d[mask].max())
    span = max(far - near, 1e-6)
    # background sits a little behind the farthest point, so the silhouette is the strongest
    # edge; Canny runs on float gradients of the blurred depth (no 8-bit staircase edges)
    depth = np.where(mask, (d - near) / span * 0.8, 1.0).astype(F)
    img = cv2.GaussianBlur(depth * 255, (0, 0), sigma)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    q = 8.0  # int16 gradients with 1/8 sub-level precision
    edges = cv2.Canny(np.clip(gx * q, -32767, 32767).astype(np.int16), np.clip(gy * q, -32767, 32767).astype(np.int16),
                      low * q, high * q, L2gradient=True) > 0
    if crease_deg is not None:
        edges |= _creases(r, crease_deg)
    return cv2.ximgproc.thinning(edges.astype(np.uint8) * 255) > 0


def _creases(r: Render, crease_deg: float, min_pixels: int = 8) -> np.ndarray:
    """Pixels where the (lightly blurred) normal turns by more than `crease_deg` between
    neighbours on one surface; specks shorter than `min_pixels` are meshing noise."""
    mask = r.mask
    weight = cv2.GaussianBlur(mask.astype(F), (0, 0), 0.8)
    n = cv2.GaussianBlur(r.normal * mask[..., None], (0, 0), 0.8) / np.maximum(weight, 1e-6)[..., None]
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-6)
    cos = np.cos(np.deg2rad(crease_deg))
    d = np.where(mask, r.depth, 1e6)
    same = np.abs(np.diff(d, axis=1)) < 0.02, np.abs(np.diff(d, axis=0)) < 0.02
    crease = np.zeros_like(mask)
    crease[:, 1:] |= (np.sum(n[:, 1:] * n[:, :-1], -1) < cos) & same[0]
    crease[1:, :] |= (np.sum(n[1:] * n[:-1], -1) < cos) & same[1]
    crease &= cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    count, labels, stats, _ = cv2.connectedComponentsWithStats(crease.astype(np.uint8), connectivity=8)
    return (stats[:, cv2.CC_STAT_AREA] >= min_pixels)[labels] & crease


def draw_edges(edges: np.ndarray, width: float = 1.5) -> np.ndarray:
    """Edge map -> ink image with strokes about `width` pixels wide, anti-aliased."""
    ink = edges.astype(F)
    if width > 1:
        ink = cv2.GaussianBlur(cv2.dilate(ink, np.ones((2, 2), np.uint8), iterations=max(int(width) - 1, 0))
                               if width >= 2 else ink, (0, 0), 0.5 * width)
        ink = np.clip(ink * 2.5, 0, 1)
    return (255 * (1 - ink)).astype(np.uint8)


def outline(r: Render, width: float = 1.5, **kw) -> np.ndarray:
    """(ii) Outline sketch of a view."""
    return draw_edges(outline_edges(r, **kw), width)


def partial(mesh, camera, keep: np.ndarray, width: float = 1.5, size: int = SIZE, window=None) -> tuple[np.ndarray, Render]:
    """(iii) Partial outline: the outline of the shape with only the parts where `keep`
    (P,) is true, so hidden surfaces behind the removed parts appear as they would.
    `window` frames it like the full view's render (see `render`)."""
    from .render import render

    r = render(mesh.subset(keep[mesh.face_part]), camera, size, window=window)
    return outline(r, width), r


def see_through(mesh, camera, width: float = 1.5, size: int = SIZE, window=None) -> np.ndarray:
    """See-through outline, the way people draw a chair on paper: every part's outline drawn
    whole, as if the others were glass, so a back leg shows behind the seat and the front
    legs. Each part is rendered alone in the full view's `window` and its edges are joined."""
    from .render import render

    edges = None
    for part in np.unique(mesh.face_part):
        e = outline_edges(render(mesh.subset(mesh.face_part == part), camera, size, window=window))
        edges = e if edges is None else edges | e
    return draw_edges(edges, width)


def trace(edges: np.ndarray, min_length: int = 6) -> list[np.ndarray]:
    """Thin edge map -> polylines (K, 2) float (x, y), following 8-connected pixel chains.

    Chains start at end points, then at junctions, then anywhere on loops; each pixel
    belongs to one chain."""
    ys, xs = np.nonzero(edges)
    if len(xs) == 0:
        return []
    H, W = edges.shape
    index = -np.ones((H + 2, W + 2), np.int64)
    index[ys + 1, xs + 1] = np.arange(len(xs))
    offsets = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
    nbr = np.stack([index[ys + 1 + dy, xs + 1 + dx] for dy, dx in offsets], 1)  # (N, 8)
    degree = (nbr >= 0).sum(1)
    visited = np.zeros(len(xs), bool)
    order = np.concatenate([np.nonzero(degree == 1)[0], np.nonzero(degree > 2)[0], np.nonzero(degree == 2)[0]])
    neighbours = [row[row >= 0].tolist() for row in nbr]
    chains = []
    for start in order:
        if visited[start]:
            continue
        chain = [start]
        visited[start] = True
        cur = start
        while True:
            nxt = [j for j in neighbours[cur] if not visited[j]]
            if not nxt:
                break
            # prefer 4-connected steps, which keeps the chain on the thin line
            nxt.sort(key=lambda j: abs(xs[j] - xs[cur]) + abs(ys[j] - ys[cur]))
            cur = nxt[0]
            visited[cur] = True
            chain.append(cur)
        if len(chain) >= min_length:
            chains.append(np.stack([xs[chain], ys[chain]], 1).astype(F))
    return chains


def smooth_polyline(pts: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Chaikin corner cutting, keeping the end points."""
    for _ in range(iterations):
        if len(pts) < 3:
            return pts
        q = 0.75 * pts[:-1] + 0.25 * pts[1:]
        r = 0.25 * pts[:-1] + 0.75 * pts[1:]
        pts = np.concatenate([pts[:1], np.stack([q, r], 1).reshape(-1, 2), pts[-1:]])
    return pts


def resample(pts: np.ndarray, step: float) -> np.ndarray:
    """The polyline resampled at equal arc length `step`."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    if s[-1] < 1e-6:
        return pts[:1]
    t = np.linspace(0, s[-1], max(int(s[-1] / step), 1) + 1)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], 1).astype(F)


def length(pts: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def draw_strokes(strokes: list[np.ndarray], size: int | tuple[int, int], widths=None,
                 darkness=None) -> np.ndarray:
    """Polylines -> ink image; `widths` per stroke, scalar or per point; `darkness` in [0, 1]."""
    h, w = (size, size) if isinstance(size, int) else size
    scale = 4  # draw 4x larger and shrink: cheap anti-aliasing with sub-pixel widths
    ink = np.zeros((h * scale, w * scale), F)
    for i, s in enumerate(strokes):
        wi = 1.5 if widths is None else widths[i]
        wi = np.broadcast_to(np.asarray(wi, F), (len(s),))
        di = 1.0 if darkness is None else float(darkness[i])
        p = np.round(np.asarray(s) * scale + scale / 2).astype(np.int32)
        if len(p) == 1:
            cv2.circle(ink, tuple(p[0]), max(int(wi[0] * scale / 2), 1), di, -1)
            continue
        # segment k is drawn wi[k] wide; a run of segments of one width is one polyline: the
        # same pixels as a line per segment, without a Python call per point (5 -> 2 ms a sketch)
        thickness = np.maximum(np.round(wi[:-1] * scale), 1).astype(np.int64)
        runs = np.flatnonzero(np.diff(thickness)) + 1
        for a, b in zip([0, *runs.tolist()], [*runs.tolist(), len(thickness)]):
            cv2.polylines(ink, [p[a:b + 1]], False, di, int(thickness[a]), cv2.LINE_8)
    ink = cv2.resize(ink, (w, h), interpolation=cv2.INTER_AREA)
    return (255 * (1 - np.clip(ink, 0, 1))).astype(np.uint8)


def abstract(r: Render, rng: np.random.Generator, strokes: int = 8) -> tuple[np.ndarray, list[np.ndarray]]:
    """(iv) Abstract sketch: about `strokes` long smooth strokes that carry the outline.

    Traced outline chains are simplified hard, split at sharp corners, and the longest
    pieces are kept and smoothed; the stroke width is drawn at random. Returns the image
    and the strokes (pixel coordinates of the view)."""
    pieces = []
    for chain in trace(outline_edges(r, crease_deg=None), min_length=10):
        simple = cv2.approxPolyDP(chain.reshape(-1, 1, 2), epsilon=rng.uniform(2.0, 4.0), closed=False).reshape(-1, 2)
        pieces.extend(_split_at_corners(simple.astype(F), max_turn_deg=75))
    pieces.sort(key=length, reverse=True)
    n = int(np.clip(rng.normal(strokes, 1.5), 4, 12))
    chosen = [smooth_polyline(resample(p, 6.0), 3) + rng.normal(0, 0.6, (1, 2)).astype(F) for p in pieces[:n]]
    width = rng.uniform(1.2, 4.0)
    return draw_strokes(chosen, r.depth.shape, [width] * len(chosen)), chosen


def _pen_line(chain: np.ndarray) -> np.ndarray:
    """A traced pixel chain as a pen would draw it: its staircase removed (Douglas-Peucker
    within a pixel), resampled every 3 pixels and then smoothed, so that corner cutting on
    long segments cannot round every corner."""
    simple = cv2.approxPolyDP(chain.reshape(-1, 1, 2), 1.0, False).reshape(-1, 2).astype(F)
    return smooth_polyline(resample(simple, 3.0), 2)


def _split_at_corners(pts: np.ndarray, max_turn_deg: float) -> list[np.ndarray]:
    """Cut a polyline where it turns by more than `max_turn_deg`; the pieces share the corner."""
    if len(pts) < 3:
        return [pts]
    d = np.diff(pts, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    turn = np.degrees(np.arccos(np.clip(np.sum(d[:-1] * d[1:], 1), -1, 1)))
    bounds = np.r_[0, np.nonzero(turn > max_turn_deg)[0] + 1, len(pts) - 1]
    return [pts[a:b + 1] for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def freehand(r: Render, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    """(v) Freehand-like sketch: the outline redrawn by an unsteady hand.

    Each traced stroke gets a low-frequency wobble, may overshoot its ends, may break
    into pieces with gaps, and is drawn with uneven pressure (width and darkness)."""
    H, W = r.depth.shape
    strokes, widths, darkness = [], [], []
    base_width = rng.uniform(1.0, 2.5)
    drift = _smooth_field(rng, (H, W), amplitude=rng.uniform(0.5, 3.0), scale=W / 3)
    for chain in trace(outline_edges(r, crease_deg=rng.choice([None, 50.0])), min_length=8):
        pts = resample(_pen_line(chain), 3.0)   # the wobble and the breaks count points 3 pixels apart
        if len(pts) < 2:
            continue
        for piece in _break(pts, rng):
            if len(piece) < 2:
                continue
            piece = _overshoot(piece, rng)
            piece = _wobble(piece, rng)
            xi = np.clip(piece[:, 0].astype(int), 0, W - 1)
            yi = np.clip(piece[:, 1].astype(int), 0, H - 1)
            piece = piece + drift[yi, xi]
            t = np.linspace(0, np.pi, len(piece))
            pressure = 0.6 + 0.4 * np.sin(t) ** rng.uniform(0.3, 1.0)  # lighter at the ends
            strokes.append(piece)
            widths.append(base_width * pressure * rng.uniform(0.8, 1.2))
            darkness.append(rng.uniform(0.6, 1.0))
    return draw_strokes(strokes, (H, W), widths, darkness), strokes


def stick(r: Render, rng: np.random.Generator, thin: tuple[float, float] = (0.025, 0.05)) -> tuple[np.ndarray, list[np.ndarray]]:
    """(vi) Stick sketch, the way people draw legs, rods and boards seen edge-on: every part
    whose visible region is thinner than a random share of the page (`thin`) becomes one
    line along its middle; the other parts keep their outline, cut where a thin part
    passes in front. Not one of the paper's styles: its outlines always draw a rod's two
    edges, which hand drawings rarely do. Returns the image and the strokes."""
    H, W = r.part.shape
    limit = rng.uniform(*thin) * W / 2   # largest half-width of a thin part, in pixels
    sticks = np.zeros((H, W), bool)
    for p in np.unique(r.part[r.part >= 0]):
        region = (r.part == p).astype(np.uint8)
        if cv2.distanceTransform(np.pad(region, 1), cv2.DIST_L2, 3).max() <= limit:
            sticks |= region > 0
    edges = outline_edges(r, crease_deg=rng.choice([None, 50.0]))
    if sticks.any():
        thin_ink = sticks.astype(np.uint8)
        cover = cv2.dilate(thin_ink, np.ones((5, 5), np.uint8)) > 0
        skeleton = cv2.ximgproc.thinning(thin_ink * 255, thinningType=cv2.ximgproc.THINNING_GUOHALL) > 0
        edges = (edges & ~cover) | skeleton
    strokes = [_pen_line(c) for c in trace(edges, min_length=5)]
    width = rng.uniform(1.0, 2.5)
    return draw_strokes(strokes, (H, W), [width] * len(strokes)), strokes


def _smooth_field(rng, shape, amplitude: float, scale: float) -> np.ndarray:
    """A smooth random 2D displacement field (H, W, 2) of about `amplitude` pixels."""
    h, w = shape
    coarse = rng.normal(0, 1, (max(int(h / scale), 2), max(int(w / scale), 2), 2)).astype(F)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC) * amplitude


def _wobble(pts: np.ndarray, rng) -> np.ndarray:
    """Offset along the stroke normal by a sum of two slow sines."""
    d = np.gradient(pts, axis=0)
    normal = np.stack([-d[:, 1], d[:, 0]], 1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    s = np.arange(len(pts)) * 3.0
    off = sum(rng.uniform(0.3, 1.5) * np.sin(2 * np.pi * s / rng.uniform(30, 120) + rng.uniform(0, 6.3)) for _ in range(2))
    return (pts + normal * off[:, None]).astype(F)


def _overshoot(pts: np.ndarray, rng) -> np.ndarray:
    """Extend one or both ends along their tangent, as a quick hand does."""
    out = [pts]
    for end, sign in ((0, -1), (-1, 1)):
        if rng.random() < 0.4:
            tangent = pts[end] - pts[end + (1 if end == 0 else -1)] if len(pts) > 1 else np.zeros(2, F)
            tangent = tangent / max(np.linalg.norm(tangent), 1e-9)
            extra = pts[end] + tangent * rng.uniform(2, 8)
            out.insert(0 if end == 0 else len(out), extra[None])
    return np.concatenate(out).astype(F)


def _break(pts: np.ndarray, rng) -> list[np.ndarray]:
    """Split a long stroke at random places, leaving small gaps."""
    if len(pts) < 12 or rng.random() < 0.5:
        return [pts]
    cuts = np.sort(rng.choice(np.arange(4, len(pts) - 4), size=min(int(rng.integers(1, 3)), len(pts) // 8), replace=False))
    pieces, start = [], 0
    for c in cuts:
        pieces.append(pts[start:c])
        start = c + int(rng.integers(1, 3))
    pieces.append(pts[start:])
    return pieces


# ---------------------------------------------------------------- augmentation

def augment(image: np.ndarray, rng: np.random.Generator, perspective: float = 0.08, flip: float = 0.5,
            width: tuple[int, int] = (-1, 1), bold: float = 0.3, bold_radius: tuple[int, int] = (1, 3),
            degrade: float = 0.0, with_warp: bool = False):
    """Training-time augmentation of a normalized sketch: random perspective warp,
    horizontal flip, stroke width change. The ink is eroded or dilated by up to one pixel,
    or, with chance `bold`, thickened by a disc of radius `bold_radius` pixels: a marker or
    a thick pen, whose lines are about 2 to 6 px wider than the corpus's 1-5 px. With chance
    `degrade` the sketch then goes through `camera_artefacts` and the ink steps of `prepare`,
    as a photographed or rescaled drawing reaches the network. `with_warp`: also the (3, 3)
    homography that takes a pixel of `image` to the same point of the result (warp and flip)."""
    h, w = image.shape
    src = np.array([[0, 0], [w, 0], [w, h], [0, h]], F)
    dst = (src + rng.uniform(-perspective, perspective, (4, 2)) * [w, h]).astype(F)
    moved = cv2.getPerspectiveTransform(src, dst)
    out = cv2.warpPerspective(image, moved, (w, h), borderValue=255)
    if rng.random() < flip:
        out = out[:, ::-1]
        moved = np.array([[-1, 0, w - 1], [0, 1, 0], [0, 0, 1]]) @ moved
    # eroding the paper dilates the ink
    if rng.random() < bold:
        r = int(rng.integers(bold_radius[0], bold_radius[1] + 1))
        out = cv2.erode(out, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    else:
        k = int(rng.integers(width[0], width[1] + 1))
        if k > 0:
            out = cv2.erode(out, np.ones((2, 2), np.uint8))
        elif k < 0:
            out = cv2.dilate(out, np.ones((2, 2), np.uint8))
    if degrade and rng.random() < degrade:
        degraded = darken_faint_ink(camera_artefacts(out, rng))
        if np.count_nonzero(degraded < 200):   # a few faint dots can blur away: then the sketch stays as it was
            out = even_strokes(degraded)
    out = np.ascontiguousarray(out)
    return (out, moved) if with_warp else out


def camera_artefacts(image: np.ndarray, rng: np.random.Generator, scale: tuple[float, float] = (0.3, 0.8),
                     blur: tuple[float, float] = (0.4, 1.5), quality: tuple[int, int] = (20, 85)) -> np.ndarray:
    """What a camera, a scanner or a resize does to a drawing, at random: the page taken at
    `scale` of its pixels per side and brought back (bilinear or bicubic), blurred by a
    Gaussian of sigma `blur` px, stored as JPEG at `quality`. Each step happens with chance
    1/2, and at least one does."""
    steps = rng.random(3) < 0.5
    if not steps.any():
        steps[rng.integers(3)] = True
    h, w = image.shape
    out = image
    if steps[0]:
        s = rng.uniform(*scale)
        small = cv2.resize(out, (max(int(w * s), 1), max(int(h * s), 1)), interpolation=cv2.INTER_AREA)
        out = cv2.resize(small, (w, h), interpolation=(cv2.INTER_LINEAR, cv2.INTER_CUBIC)[int(rng.integers(2))])
    if steps[1]:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(*blur))
    if steps[2]:
        out = jpeg(out, int(rng.integers(quality[0], quality[1] + 1)))
    return out


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """A grayscale page stored as JPEG at `quality` and read back."""
    return cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_GRAYSCALE)


def vectorize(image: np.ndarray, min_length: int = 6, tolerance: float = 0.8) -> list[np.ndarray]:
    """A line drawing (uint8, dark ink on light paper) -> its strokes as polylines (K, 2) of
    pixel coordinates: the ink thinned to one-pixel lines, traced, and simplified."""
    ink = cv2.ximgproc.thinning(((to_gray(image) < 128) * 255).astype(np.uint8)) > 0
    return [cv2.approxPolyDP(c[:, None], tolerance, False)[:, 0] for c in trace(ink, min_length)]
