"""A real `sens serve` on loopback, shared by the server and browser tests; the canonical
frame's checks, shared by the generator's tests and the foreign chairs'."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.topology import free_port


class RunningServer:
    def __init__(self, app, port: int):
        import uvicorn

        self.app, self.port = app, port
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                                                    ws_max_size=1 << 20))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def __enter__(self):
        self.thread.start()
        deadline = time.time() + 60
        while not self.server.started:
            if time.time() > deadline or not self.thread.is_alive():
                raise RuntimeError("the server did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(10)


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """The app on the shipped weights, with the default configuration (a fresh database
    file), on a free port."""
    from backend.server import ServerConfig, create_app

    config = ServerConfig(database=str(tmp_path_factory.mktemp("db") / "sens.db"))
    with RunningServer(create_app(config), free_port()) as running:
        yield running


@pytest.fixture(scope="session")
def photographed():
    """name -> tests/sketches/NAME.png as a phone would photograph it (darker corners, sensor
    noise), JPEG bytes."""
    from model.eval_sketch import PAPER

    def photo(name: str) -> bytes:
        page = cv2.imread(str(Path(__file__).parent / "sketches" / f"{name}.png"), cv2.IMREAD_GRAYSCALE)
        return cv2.imencode(".jpg", PAPER["darker corners (40 % of the light)"](page))[1].tobytes()
    return photo


def assert_canonical(shape):
    """Labelled parts numbered 0..k-1 a label; longest side 1.8, centred on its box, +y up
    (chairs and lamps stand on the floor); every part owns some of the surface. Returns the
    shape's mesh at 129^3."""
    from model.data.shapes import LABELS
    from model.data.surface import shape_mesh

    assert all(label in LABELS for label in shape.labels)
    for label in set(shape.labels):
        assert sorted(p.instance for p in shape.parts if p.label == label) == list(range(shape.labels.count(label)))
    mesh = shape_mesh(shape, 129)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    assert np.max(hi - lo) == pytest.approx(1.8, abs=0.02), f"{shape.family} {shape.seed}"
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=0.02)
    assert lo[1] < -0.3 or shape.category == "airplane", f"{shape.family} {shape.seed}"
    owned = np.bincount(mesh.face_part, minlength=len(shape.parts))
    assert (owned > 0).all(), f"{shape.family} {shape.seed}: a part owns no surface"
    return mesh
