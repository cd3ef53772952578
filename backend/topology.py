"""`sens topology up`: the deployment's shape on one machine, without Docker.

PostgreSQL (Debian's package, a throw-away cluster in a temporary folder, or a given URL),
several `sens serve` replicas on loopback ports, and nginx in front of them, hashing the
`session` query parameter (the room id) consistently, so that every member of a room reaches
the same replica. The tests start and stop it; `docker-compose.yml` is the same topology
in containers.
"""
from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

NGINX = """worker_processes 1;
pid {root}/nginx.pid;
error_log {root}/nginx-error.log warn;
events {{ worker_connections 4096; }}
http {{
    access_log {root}/nginx-access.log;
    client_body_temp_path {root}/nginx-body;
    proxy_temp_path {root}/nginx-proxy;
    fastcgi_temp_path {root}/nginx-fastcgi;
    uwsgi_temp_path {root}/nginx-uwsgi;
    scgi_temp_path {root}/nginx-scgi;
{body}
}}
"""

# shared with deploy/nginx.conf: a room (the session id in ?session=) always reaches one replica
ROUTER = """    map $http_upgrade $connection_upgrade {{ default upgrade; '' close; }}
    upstream sens {{
        hash $arg_session consistent;
{servers}
    }}
    server {{
        listen {listen};
        client_max_body_size 8m;
        location / {{
            proxy_pass http://sens;
            proxy_http_version 1.1;
            proxy_set_header Upgrade $http_upgrade;
            proxy_set_header Connection $connection_upgrade;
            proxy_set_header Host $host;
            proxy_read_timeout 3600s;
        }}
    }}"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn_serve(port: int, env: dict[str, str] | None = None, *args: str, **popen) -> subprocess.Popen:
    """A `sens serve` process of this checkout on loopback `port`, with extra environment and flags."""
    return subprocess.Popen([sys.executable, "-m", "backend.cli", "serve", "--port", str(port), *args], cwd=ROOT,
                            env={**os.environ, **(env or {})}, **popen)


def wait_http(url: str, seconds: float = 90, process: subprocess.Popen | None = None) -> None:
    deadline = time.time() + seconds
    while True:
        try:
            urllib.request.urlopen(url, timeout=2)
            return
        except OSError:
            if time.time() > deadline or (process is not None and process.poll() is not None):
                raise RuntimeError(f"{url} did not answer")
            time.sleep(0.3)


class LocalPostgres:
    """A throw-away PostgreSQL cluster from the Debian package, on a Unix socket."""

    def __init__(self):
        found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
        if not found:
            raise RuntimeError("no PostgreSQL server: install Debian's postgresql package (./dev test does)")
        self.bin = os.path.dirname(found[-1])
        self.root = tempfile.mkdtemp(prefix="sens-pg-")
        self.data = os.path.join(self.root, "data")   # the cluster's files
        self.port = free_port()

    def _run(self, *cmd):
        as_postgres = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
        # run from the cluster's own folder: the postgres user may not enter the checkout's
        subprocess.run([*as_postgres, *cmd], check=True, capture_output=True, text=True, cwd=self.root)

    @property
    def url(self) -> str:
        return f"postgresql://postgres@/sens?host={self.root}&port={self.port}"

    def start(self) -> "LocalPostgres":
        if os.geteuid() == 0:
            shutil.chown(self.root, "postgres")
        self._run(f"{self.bin}/initdb", "-D", self.data, "-A", "trust", "-U", "postgres")
        self.up()
        self._run(f"{self.bin}/createdb", "-h", self.root, "-p", str(self.port), "-U", "postgres", "sens")
        return self

    def up(self) -> None:
        """The server of the cluster running (again, after `down`)."""
        self._run(f"{self.bin}/pg_ctl", "-D", self.data, "-l", os.path.join(self.root, "log"),
                  "-w", "-o", f"-p {self.port} -k {self.root} -c listen_addresses=''", "start")

    def down(self) -> None:
        """The server stopped, every connection to it cut; the cluster's data stay for `up`."""
        self._run(f"{self.bin}/pg_ctl", "-D", self.data, "-m", "fast", "-w", "stop")

    def stop(self) -> None:
        try:
            self.down()
        finally:
            shutil.rmtree(self.root, ignore_errors=True)


class Topology:
    def __init__(self, replicas: int = 2, port: int | None = None, database: str | None = None, threads: int = 1):
        self.replicas, self.port, self.threads = replicas, port or free_port(), threads
        self.database, self.postgres = database, None
        self.root = Path(tempfile.mkdtemp(prefix="sens-topology-"))
        # nginx started as root runs its worker as nobody, which writes request bodies to
        # the temp folders here: it must be let through the folder
        self.root.chmod(0o711)
        self.servers: list[tuple[str, int, subprocess.Popen]] = []
        self.nginx: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> "Topology":
        """PostgreSQL (unless a database was named), the replicas, then nginx on the router's
        port; what cannot work (the port taken, no nginx) is said before anything starts."""
        try:
            nginx = shutil.which("nginx") or "/usr/sbin/nginx"
            if not os.access(nginx, os.X_OK):
                raise RuntimeError("no nginx: install Debian's nginx-light package (./dev test does)")
            with socket.socket() as probe:
                try:
                    probe.bind(("127.0.0.1", self.port))
                except OSError:
                    raise RuntimeError(f"port {self.port} is in use (another topology?): choose another with --port") from None
            if self.database is None:
                self.postgres = LocalPostgres().start()
                self.database = self.postgres.url
            for i in range(self.replicas):
                name, port = f"r{i + 1}", free_port()
                env = {"SENS_DATABASE": self.database, "SENS_REPLICA": name, "SENS_THREADS": str(self.threads),
                       "SENS_LOG_FORMAT": "json"}
                log = open(self.root / f"{name}.log", "w")
                process = spawn_serve(port, env, stdout=log, stderr=subprocess.STDOUT)
                self.servers.append((name, port, process))
            for name, port, process in self.servers:
                wait_http(f"http://127.0.0.1:{port}/health", process=process)
            servers = "\n".join(f"        server 127.0.0.1:{port};" for _, port, _ in self.servers)
            body = ROUTER.format(servers=servers, listen=f"127.0.0.1:{self.port}")
            (self.root / "nginx.conf").write_text(NGINX.format(root=self.root, body=body))
            self.nginx = subprocess.Popen([nginx, "-c", str(self.root / "nginx.conf"), "-p", str(self.root),
                                           "-g", "daemon off;"], stderr=subprocess.STDOUT,
                                          stdout=open(self.root / "nginx.log", "w"))
            wait_http(self.url + "/health", 30, self.nginx)
            time.sleep(0.2)
            if self.nginx.poll() is not None:   # what answered was not this nginx
                raise RuntimeError(f"nginx stopped at once (see {self.root / 'nginx.log'})")
            return self
        except BaseException:
            for log in sorted(self.root.glob("*.log")):   # what the failed parts said, before it is cleaned up
                print(f"--- {log.name}\n" + log.read_text()[-3000:], file=sys.stderr)
            self.stop()
            raise

    def exited(self) -> list[tuple[str, int, int, Path]]:
        """The replicas that have stopped by themselves: (name, port, exit code, log)."""
        return [(name, port, process.returncode, self.root / f"{name}.log")
                for name, port, process in self.servers if process.poll() is not None]

    def stop(self, keep_logs: bool = False) -> None:
        """Everything down; the logs go with the temp folder unless `keep_logs`."""
        if self.nginx is not None:
            self.nginx.terminate()
            self.nginx.wait(10)
        for _, _, process in self.servers:
            process.terminate()      # graceful: the job in flight ends, the log is flushed
        for _, _, process in self.servers:
            try:
                process.wait(20)
            except subprocess.TimeoutExpired:
                process.kill()
        if self.postgres is not None:
            self.postgres.stop()
        if not keep_logs:
            shutil.rmtree(self.root, ignore_errors=True)
