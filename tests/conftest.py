"""A real `sens serve` on loopback, shared by the server and browser tests."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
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
