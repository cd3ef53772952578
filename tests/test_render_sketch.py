"""Renderer and sketch styles: depth is right, outlines sit on the silhouette, the
normalization is invariant to where and how large the sketch was drawn."""
import cv2
import numpy as np
import pytest
import trimesh

from model.data import sketch as S
from model.data.render import Camera, render
from model.data.shapes import generate
from model.data.surface import Mesh, shape_mesh

F = np.float32


def sphere_mesh(radius=0.5, center=(0, 0, 0), part=0) -> Mesh:
    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    s.apply_translation(center)
    return Mesh(s.vertices.astype(F), s.faces.astype(np.int32), np.full(len(s.faces), part, np.int16))


def merge(*meshes: Mesh) -> Mesh:
    offset = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(np.concatenate([m.vertices for m in meshes]), np.concatenate([m.faces + o for m, o in zip(meshes, offset)]),
                np.concatenate([m.face_part for m in meshes]))


def test_depth_of_a_sphere_is_exact():
    cam = Camera(azimuth=0, elevation=0, distance=3.0, fov=40)
    r = render(sphere_mesh(0.5), cam, 256)
    assert r.depth[128, 128] == pytest.approx(2.5, abs=0.01)   # nearest point of the sphere
    # silhouette radius: the sphere subtends asin(0.5/3) from the eye
    focal = 128 / np.tan(np.deg2rad(20))
    expected = np.pi * (focal * np.tan(np.arcsin(0.5 / 3))) ** 2
    assert r.mask.sum() == pytest.approx(expected, rel=0.03)
    assert r.normal[128, 128] == pytest.approx([0, 0, 1], abs=0.02)  # camera space: facing the viewer
    assert np.isinf(r.depth[0, 0]) and r.part[0, 0] == -1


def test_nearer_part_wins_and_azimuth_turns_the_camera():
    mesh = merge(sphere_mesh(0.3, (0, 0, 0.5), part=1), sphere_mesh(0.3, (0, 0, -0.5), part=2))
    front = render(mesh, Camera(azimuth=0, elevation=0, distance=3.0))
    assert front.part[128, 128] == 1                     # the +z sphere hides the other
    back = render(mesh, Camera(azimuth=180, elevation=0, distance=3.0))
    assert back.part[128, 128] == 2
    side = render(mesh, Camera(azimuth=90, elevation=0, distance=3.0))  # camera on +x: +z is to the left
    left, right = side.part[128, :128], side.part[128, 128:]
    assert (left == 1).sum() > 20 and (right == 2).sum() > 20 and not (left == 2).any()


@pytest.mark.parametrize("azimuth", [0.0, 180.0, 60.0])
def test_a_plan_view_does_not_turn_over_as_it_reaches_straight_down(azimuth):
    # a +z sphere (the front) and a -z one: from behind (azimuth 180) the front is up the page,
    # from the front it is down, just short of straight down and straight down alike
    mesh = merge(sphere_mesh(0.2, (0, 0, 0.6), part=1), sphere_mesh(0.2, (0, 0, -0.6), part=2))
    rows = []
    for elevation in (80.0, 89.9, 90.0):
        r = render(mesh, Camera(azimuth=azimuth, elevation=elevation, distance=3.0))
        rows.append(np.nonzero(r.part == 1)[0].mean() - np.nonzero(r.part == 2)[0].mean())
    assert all(abs(row) > 20 for row in rows) and len({np.sign(row) for row in rows}) == 1
    assert (rows[0] < 0) == (abs(azimuth) > 90)   # image rows grow down the page


def test_back_face_culling_changes_nothing_on_a_closed_mesh():
    mesh = shape_mesh(generate("chair", 2), 65)
    cam = Camera(30, 20, 3.4)
    a, b = render(mesh, cam), render(mesh, cam, two_sided=True)
    assert np.array_equal(a.part, b.part)
    np.testing.assert_allclose(a.depth[a.mask], b.depth[b.mask], atol=1e-5)


@pytest.fixture(scope="module")
def chair_view():
    mesh = shape_mesh(generate("chair", 7), 129, 16000)
    return mesh, render(mesh, Camera(35, 20, 3.4))


def test_outline_lies_on_the_silhouette(chair_view):
    _, r = chair_view
    edges = S.outline_edges(r)
    mask = r.mask.astype(np.uint8)
    boundary = (mask - cv2.erode(mask, np.ones((3, 3), np.uint8))) > 0
    near_edge = cv2.dilate(edges.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert near_edge[boundary].mean() > 0.95          # the silhouette is drawn
    on_shape = cv2.dilate(mask, np.ones((5, 5), np.uint8)) > 0
    assert on_shape[edges].all()                      # and nothing is drawn off the shape
    assert edges.sum() > boundary.sum()               # interior depth edges too


def test_every_style_draws_a_normalized_sketch(chair_view):
    mesh, r = chair_view
    rng = np.random.default_rng(0)
    box = S.ink_box(r.mask)
    keep = np.zeros(mesh.face_part.max() + 1, bool)
    keep[0] = True
    images = {
        "shaded": S.normalize(S.shaded(r), box),
        "outline": S.normalize(S.outline(r), box),
        "partial": S.normalize(S.partial(mesh, r.camera, keep)[0], box),
        "abstract": S.normalize(S.abstract(r, rng)[0], box),
        "freehand": S.normalize(S.freehand(r, rng)[0], box),
        "stick": S.normalize(S.stick(r, rng)[0], box),
    }
    for name, image in images.items():
        assert image.shape == (256, 256) and image.dtype == np.uint8, name
        ink = image < 128
        assert 50 < ink.sum() < 0.6 * ink.size, name
    # the partial sketch (the seat alone) has far less ink than the full outline
    assert (images["partial"] < 128).sum() < 0.6 * (images["outline"] < 128).sum()
    _, strokes = S.abstract(r, np.random.default_rng(1))
    assert 4 <= len(strokes) <= 12


def test_the_bold_test_style_is_the_outline_with_a_marker(chair_view):
    from model.data.build import sketch_view

    mesh, r = chair_view
    drawn = {style: image for style, image, _ in
             sketch_view(mesh, r.camera, ["outline", "bold"], mesh.face_part.max() + 1, np.random.default_rng(0), 256)}
    thin, bold = drawn["outline"] < 128, drawn["bold"] < 128
    assert bold.sum() > 2 * thin.sum()
    assert cv2.dilate(bold.astype(np.uint8), np.ones((5, 5), np.uint8))[thin].mean() > 0.95  # the same lines
    with pytest.raises(ValueError, match="unknown sketch style"):
        list(sketch_view(mesh, r.camera, ["crayon"], 2, np.random.default_rng(0), 256))


def test_freehand_differs_from_the_outline_but_follows_it(chair_view):
    _, r = chair_view
    box = S.ink_box(r.mask)
    clean = S.normalize(S.outline(r), box) < 128
    hand = S.normalize(S.freehand(r, np.random.default_rng(3))[0], box) < 128
    assert (hand != clean).mean() > 0.01
    near_clean = cv2.dilate(clean.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    assert near_clean[hand].mean() > 0.85
    # an unsteady hand, not a trembling one: the wobble's wavelength is tens of pixels, so a
    # stroke is barely longer than its 10-pixel chords (a wobble at 4x the frequency makes it 6-10 %)
    for seed in range(3):
        strokes = [p for p in S.freehand(r, np.random.default_rng(seed))[1] if S.length(p) > 40]
        assert np.median([S.length(p) / S.length(S.resample(p, 10.0)) for p in strokes]) < 1.045


def _runs(column: np.ndarray) -> int:
    """How many separate stretches of ink a line of pixels crosses."""
    return int(np.sum(np.diff(column.astype(np.int8)) == 1) + column[0])


def test_stick_draws_a_rod_as_one_line_and_a_block_as_its_outline():
    block = trimesh.creation.box((0.8, 0.8, 0.8))
    rod = trimesh.creation.cylinder(radius=0.04, height=1.2, transform=trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    rod.apply_translation((0, -0.7, 0))
    parts = [Mesh(m.vertices.astype(F), m.faces.astype(np.int32), np.full(len(m.faces), k, np.int16)) for k, m in enumerate((block, rod))]
    r = render(merge(*parts), Camera(0, 0, 3.0, 40))
    rod_rows = np.nonzero((r.part == 1).any(1))[0]
    column = 128 + 50                                     # right of the block, through the rod
    band = slice(rod_rows.min() - 4, rod_rows.max() + 5)
    outline = S.outline(r) < 128
    stick = S.stick(r, np.random.default_rng(0), thin=(0.05, 0.05))[0] < 128
    assert _runs(outline[band, column]) == 2              # the outline draws both edges of the rod
    assert _runs(stick[band, column]) == 1                # the stick sketch one line along it
    block_edge = (r.part == 0).any(0).nonzero()[0].max()  # the block's right side, drawn by both
    assert outline[96:160, block_edge - 2:block_edge + 3].any(1).all()
    assert stick[96:160, block_edge - 2:block_edge + 3].any(1).all()


def test_thin_lines_are_grown_to_the_corpus_width_and_other_sketches_kept(chair_view):
    from model.data.build import sketch_view

    mesh, r = chair_view
    drawn = {style: image for style, image, _ in sketch_view(mesh, r.camera, ["outline", "thin", "shaded"],
                                                              mesh.face_part.max() + 1, np.random.default_rng(0), 256)}
    assert drawn["thin"].shape == (1024, 1024)
    normalized_width = lambda image: S.stroke_width(S.normalize(image) < 200)
    assert normalized_width(drawn["thin"]) <= 1.0                     # a faint trace once normalized
    grown = S.even_strokes(drawn["thin"])
    assert S.THIN_STROKE < normalized_width(grown) < 2 * S.STROKE
    assert grown.min() == drawn["thin"].min()                           # as dark as it was drawn
    lines = S.normalize(drawn["outline"]) < 200
    assert cv2.dilate(lines.astype(np.uint8), np.ones((7, 7), np.uint8))[S.normalize(grown) < 128].mean() > 0.9
    for style in ("outline", "shaded"):                                 # wide enough already: untouched
        assert S.even_strokes(drawn[style]) is drawn[style]


def test_the_corpus_styles_pass_the_paper_frame_and_faint_ink_steps_as_they_are(chair_view):
    """Inference levels unevenly lit paper, drops frames and darkens faint pencil; what the corpus draws (on
    white, in dark ink, or shaded) must reach the network as the network was trained on it."""
    from model.data.build import sketch_view

    mesh, r = chair_view
    styles = [*S.STYLES, *S.LATER_STYLES]
    for style, image, _ in sketch_view(mesh, r.camera, styles, mesh.face_part.max() + 1, np.random.default_rng(0), 256):
        assert S.level_paper(image) is image and S.drop_frame(image) is image and S.darken_faint_ink(image) is image, style


def test_bold_light_lines_on_a_dark_page_are_read_dark_on_light():
    """Marker-wide white lines on black whiten many tiles, as white paper does; the page is
    dark to its edges, so it is a dark page all the same. A black drawing that fills most of
    a white page keeps its white paper."""
    page = np.full((256, 256), 255, np.uint8)
    for a, b in [((60, 30), (70, 140)), ((70, 140), (200, 140)), ((70, 140), (70, 230)), ((200, 140), (200, 230)),
                 ((60, 30), (190, 40)), ((190, 40), (200, 140)), ((90, 160), (90, 230)), ((180, 160), (180, 230))]:
        cv2.line(page, a, b, 0, 11)                              # a chair in 11-pixel marker lines
    inverted = 255 - page
    assert S.paper_level(inverted) == 255.0                      # its tiles alone read white paper
    assert np.array_equal(S.level_paper(inverted), page)
    assert np.array_equal(S.prepare(inverted), S.prepare(page))
    filled = np.full((256, 256), 255, np.uint8)
    filled[30:226, 30:226] = 0                                   # most of the page, white round it
    assert np.median(filled) == 0 and S.level_paper(filled) is filled


def test_the_stroke_width_of_lines_and_of_a_filled_shape():
    page = np.full((200, 200), 255, np.uint8)
    cv2.line(page, (20, 100), (180, 100), 0, 5)
    assert 4.0 < S.stroke_width(page < 200) < 8.0   # its ends are not in the skeleton: a little wider
    blob = np.full((200, 200), 255, np.uint8)
    cv2.circle(blob, (100, 100), 60, 0, -1)
    assert S.stroke_width(blob < 200) > 20


def test_the_stroke_width_floor_is_under_the_width_and_the_shortcut_grows_what_thinning_would():
    """Lines of every width (1-5 pixels) and angle on pages of 256-768 pixels: the floor never
    reads wider than the skeleton's measure, reads as wide along the axes, and even_strokes, which
    skips the thinning when the floor is wide enough, grows exactly the pages that the thinning's
    width says are too thin."""
    rng = np.random.default_rng(54)
    grown = kept = 0
    for _ in range(60):
        n = int(rng.choice([256, 512, 768]))
        page = np.full((n, n), 255, np.uint8)
        for _ in range(int(rng.integers(1, 5))):
            a, b = (tuple(int(v) for v in rng.integers(0, n, 2)) for _ in range(2))
            cv2.line(page, a, b, 0, int(rng.integers(1, 6)), cv2.LINE_AA if rng.random() < 0.5 else cv2.LINE_8)
        ink = page < 200
        assert S.stroke_width_floor(ink) <= S.stroke_width(ink) * 1.001
        width, scale = S.normalized_stroke_width(ink)
        too_thin = width < S.THIN_STROKE and round((S.STROKE - width) / scale) >= 1
        out = S.even_strokes(page)
        assert (out is not page) == too_thin
        grown, kept = grown + too_thin, kept + (not too_thin)
    assert grown > 5 and kept > 5                                    # both branches were taken
    level = np.full((64, 256), 255, np.uint8)
    level[30:33, 20:230] = 0                                           # 3 pixels wide, along x
    assert S.stroke_width_floor(level < 200) == pytest.approx(S.stroke_width(level < 200), rel=0.05)


def test_normalization_is_invariant_to_position_and_scale():
    rng = np.random.default_rng(4)
    strokes = [np.cumsum(rng.normal(0, 6, (30, 2)), 0).astype(F) for _ in range(6)]
    images = []
    for scale, shift, canvas in [(1.0, (40, 60), (300, 400)), (2.5, (200, 30), (700, 900)), (0.7, (5, 5), (200, 200))]:
        pts = [s * scale + np.array(shift, F) + 100 * scale for s in strokes]
        images.append(S.normalize(S.draw_strokes(pts, canvas, [2.0 * scale] * len(pts))))
    for other in images[1:]:
        assert np.abs(images[0].astype(F) - other).mean() < 6.0
    ink = images[0] < 128
    ys, xs = np.nonzero(ink)
    assert min(xs.min(), ys.min()) >= 8 and max(xs.max(), ys.max()) <= 247   # the margin is kept
    assert max(xs.max() - xs.min(), ys.max() - ys.min()) > 200                # and the sketch fills the square


def test_strokes_of_changing_width_are_drawn_as_one_line_per_segment_would_draw_them():
    rng = np.random.default_rng(7)
    strokes = [np.cumsum(rng.normal(0, 5, (n, 2)), 0).astype(F) + 120 for n in (1, 2, 40, 200)]
    widths = [rng.uniform(0.5, 3.5, len(s)).astype(F) for s in strokes]   # per point: many runs
    darkness = [0.4, 1.0, 0.7, 0.9]
    ink = np.zeros((4 * 240, 4 * 260), F)                                   # the reference, 4x as drawn
    for s, w, d in zip(strokes, widths, darkness):
        p = np.round(s * 4 + 2).astype(np.int32)
        if len(p) == 1:
            cv2.circle(ink, tuple(p[0].tolist()), max(int(w[0] * 2), 1), d, -1)
        for k in range(len(p) - 1):
            cv2.line(ink, tuple(p[k].tolist()), tuple(p[k + 1].tolist()), d, max(int(round(w[k] * 4)), 1), cv2.LINE_8)
    expected = (255 * (1 - np.clip(cv2.resize(ink, (260, 240), interpolation=cv2.INTER_AREA), 0, 1))).astype(np.uint8)
    image = S.draw_strokes(strokes, (240, 260), widths, darkness)
    assert (image < 250).sum() > 500
    np.testing.assert_array_equal(image, expected)


def test_normalize_accepts_colour_and_rejects_a_blank_page():
    rgb = np.full((100, 120, 3), 255, np.uint8)
    cv2.line(rgb, (10, 10), (90, 80), (0, 0, 0), 3)
    assert S.normalize(rgb).shape == (256, 256)
    with pytest.raises(ValueError, match="blank"):
        S.normalize(np.full((64, 64), 255, np.uint8))


def test_sixteen_bit_and_float_pages_read_like_eight_bit_ones():
    page = np.full((100, 120), 255, np.uint8)
    cv2.line(page, (10, 10), (90, 80), 0, 3, cv2.LINE_AA)         # anti-aliased: grey edge pixels
    expected = S.normalize(page)
    for other in (page.astype(np.uint16) * 257, page / 255.0, page.astype(np.float32)):
        assert np.abs(S.normalize(other).astype(int) - expected).max() <= 1, other.dtype
    holes = page / 255.0
    holes[0, :5] = np.nan                                          # NaN pixels are paper, not ink
    assert np.abs(S.normalize(holes).astype(int) - expected).max() <= 1


def test_augmentation_keeps_the_sketch():
    image = S.normalize(S.draw_strokes([np.array([[20, 20], [200, 220]], F)], (256, 256), [3.0]))
    rng = np.random.default_rng(5)
    for _ in range(5):
        out = S.augment(image, rng)
        assert out.shape == image.shape and out.dtype == np.uint8
        assert (out < 128).sum() > 0.4 * (image < 128).sum()
    flipped = S.augment(image, np.random.default_rng(0), perspective=0, flip=1.0, width=(0, 0), bold=0.0)
    np.testing.assert_array_equal(flipped, image[:, ::-1])


def test_camera_artefacts_soften_a_drawing_and_the_ink_steps_bring_its_lines_back():
    image = S.normalize(S.draw_strokes([np.array([[20, 20], [200, 220]], F), np.array([[40, 200], [220, 60]], F)],
                                       (256, 256), [2.0, 2.0]))
    ink = image < 128
    blurred = [S.camera_artefacts(image, np.random.default_rng(seed)) for seed in range(8)]
    assert all(b.shape == image.shape and b.dtype == np.uint8 for b in blurred)
    # every draw changes the page (at least one step always runs) and keeps the drawing where it was
    assert all(np.abs(b.astype(int) - image).mean() > 0.1 for b in blurred)
    assert all((b[ink] < 200).mean() > 0.9 and (b[~cv2.dilate(ink.astype(np.uint8), np.ones((9, 9))).astype(bool)] > 200).mean() > 0.99
               for b in blurred)
    # each step on its own: a tenth of the pixels, a wide blur, JPEG at 20
    low = S.camera_artefacts(image, np.random.default_rng(0), scale=(0.1, 0.1), blur=(3, 3), quality=(20, 20))
    assert low.min() > 0 and np.abs(low.astype(int) - image).mean() > 1
    # augment's `degrade` then runs the ink steps of inference: a faint drawing comes back dark
    pencil = (255 - (255 - image.astype(F)) * 0.4).astype(np.uint8)
    keep = dict(perspective=0, flip=0, width=(0, 0), bold=0.0)
    np.testing.assert_array_equal(S.augment(pencil, np.random.default_rng(1), **keep), pencil)
    for seed in range(4):
        assert S.camera_artefacts(pencil, np.random.default_rng(seed)).min() > 120
        degraded = S.augment(pencil, np.random.default_rng(seed), degrade=1.0, **keep)
        assert np.percentile(degraded[degraded < 230], 5) < 40
    # a few faint dots that blur away entirely stay as they were (there is no ink left to frame)
    dots = np.full((256, 256), 255, np.uint8)
    dots[100, 100] = dots[150, 60] = 190
    for seed in range(16):
        out = S.augment(dots, np.random.default_rng(seed), degrade=1.0, **keep)
        assert out.shape == dots.shape and out.min() < 255
    # and with no `degrade` the random stream is what it was, so earlier configs train as before
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    S.augment(image, rng_a)
    S.augment(image, rng_b, degrade=0.0)
    assert rng_a.random() == rng_b.random()


def test_bold_augmentation_draws_with_a_thicker_pen():
    image = S.normalize(S.draw_strokes([np.array([[20, 20], [200, 220]], F)], (256, 256), [2.0]))

    def width(a):  # ink area over skeleton length
        ink = ((a < 128) * 255).astype(np.uint8)
        return (ink > 0).sum() / (cv2.ximgproc.thinning(ink) > 0).sum()

    widths = [width(image)]
    for radius in (1, 2, 3):
        out = S.augment(image, np.random.default_rng(0), perspective=0, flip=0, bold=1.0, bold_radius=(radius, radius))
        assert (out[image < 128] < 128).all()   # the line is still there, only wider
        widths.append(width(out))
    assert widths == sorted(widths) and 2 < widths[0] < 3
    assert 3 < widths[3] - widths[0] < 8        # about 2 px wider per step of radius


def test_a_framed_render_is_the_normalized_view():
    from model.data.build import framed_render

    mesh = shape_mesh(generate("airplane", 1), 129, 16000)
    cam = Camera(40, 25, 3.6, 40)
    full = render(mesh, cam, 256)
    framed, window = framed_render(mesh, cam, 256)
    # the framed silhouette is the normalized full silhouette, at native resolution
    upscaled = S.normalize(np.where(full.mask, 0, 255).astype(np.uint8))
    assert np.mean((upscaled < 128) != framed.mask) < 0.02
    ys, xs = np.nonzero(framed.mask)
    span = max(xs.max() - xs.min(), ys.max() - ys.min()) + 1
    assert abs(span - 256 * (1 - 2 * S.MARGIN)) < 6        # fills the square up to the margin
    assert framed.mask.sum() > 1.5 * full.mask.sum()      # magnified




def test_a_shape_wider_than_the_view_is_framed_whole():
    """A wide body seen from close by with a narrow lens leaves the full view; its framed render
    holds all of it, up to the margin, as a shape inside the view is framed."""
    from model.data.build import framed_render

    wide = merge(sphere_mesh(0.45, (-0.9, 0, 0)), sphere_mesh(0.45, (0.9, 0, 0), part=1))
    cam = Camera(0, 0, 2.4, 32)
    assert render(wide, cam, 96).mask[:, 0].any()         # cut at the full view's edge
    framed, window = framed_render(wide, cam, 256)
    ys, xs = np.nonzero(framed.mask)
    margin = 256 * S.MARGIN
    assert xs.min() > margin - 4 and xs.max() < 256 - margin + 4   # both spheres, neither cut
    assert abs(xs.max() - xs.min() + 1 - 256 * (1 - 2 * S.MARGIN)) < 6
    assert set(np.unique(framed.part[framed.mask])) == {0, 1}
    assert window[0] < 0 and window[2] > 256               # the window reaches past the view
def one_behind_another() -> Mesh:
    """Part 1, a small sphere, right behind part 0 seen from the front (the camera on +z)."""
    return merge(sphere_mesh(0.5, (0, 0, 0.4), part=0), sphere_mesh(0.2, (0, 0, -0.4), part=1))


def test_a_part_hidden_behind_another_is_not_in_sight():
    from model.data.build import framed_render
    from model.eval_parts import parts_in_sight

    front = parts_in_sight(framed_render(one_behind_another(), Camera(azimuth=0, elevation=0, distance=3.0)), 3)
    side = parts_in_sight(framed_render(one_behind_another(), Camera(azimuth=90, elevation=0, distance=3.0)), 3)
    assert front.tolist() == [True, False, False]   # part 2 has no faces at all
    assert side.tolist() == [True, True, False]


def test_see_through_draws_the_part_hidden_behind_another():
    mesh = one_behind_another()
    camera = Camera(azimuth=0, elevation=0, distance=3.0)
    r = render(mesh, camera)
    # the hidden sphere's silhouette: a ring well inside the front sphere's outline
    yy, xx = np.mgrid[:256, :256]
    radius = np.hypot(xx - 127.5, yy - 127.5)
    ring = (radius > 15) & (radius < 35)
    assert not (S.outline(r, width=1.0)[ring] < 128).any()
    assert (S.see_through(mesh, camera, width=1.0)[ring] < 128).sum() > 50


def test_an_image_files_size_is_read_from_its_header_alone():
    image = (np.random.default_rng(0).random((37, 53, 3)) * 255).astype(np.uint8)
    for ext, params in [(".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]),
                        (".webp", [cv2.IMWRITE_WEBP_QUALITY, 80]), (".webp", [cv2.IMWRITE_WEBP_QUALITY, 101])]:
        data = cv2.imencode(ext, image, params)[1].tobytes()
        assert S.image_size(data) == (53, 37), (ext, params)
    png = cv2.imencode(".png", image)[1].tobytes()
    assert S.image_size(png[:20]) is None and S.image_size(b"GIF89a\x01\x00\x01\x00") is None
    # a header that promises a page of 900 million pixels, with no pixels behind it
    huge = png[:16] + (30_000).to_bytes(4, "big") * 2 + png[24:33]
    assert S.image_size(huge) == (30_000, 30_000)


def test_an_image_that_cannot_be_written_raises_instead_of_passing_silently(tmp_path):
    image = np.full((8, 8), 255, np.uint8)
    S.write_image(tmp_path / "ok.png", image)
    assert S.decode_image((tmp_path / "ok.png").read_bytes()).shape == (8, 8)
    for path in (tmp_path / "no" / "such" / "folder.png", tmp_path / "unknown.suffix"):
        with pytest.raises(OSError, match="could not write"):
            S.write_image(path, image)
        assert not path.exists()
