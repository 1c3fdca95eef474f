"""The local services behind ``make serve`` / ``tirelake serve``: start, stop and status.

Three processes, each bound to 127.0.0.1, each started like ``nohup`` (its own session, stdin
closed, stdout and stderr appended to a log file), each waited for until its health check answers:

* ``prefect`` — a Prefect server (``prefect server start``) on SQLite in ``PREFECT_HOME`` =
  ``<project>/.prefect`` (ignored by git); health: ``GET /api/health``;
* ``serve`` — the process serving the deployments ``tire-force-pipeline/local``,
  ``ingest-campaign/local``, ``build-features/local``, ``train-models/local``, ``report/local``
  (``python -m tirelake.flows.deployments``); it runs each flow run in a subprocess of its own;
  health: the five deployments exist on the server;
* ``mlflow`` — the MLflow UI (``mlflow server``) on the very store the pipeline writes (the
  tracking URI of ``tirelake.tracking``: ``MLFLOW_TRACKING_URI``, else params.yaml
  ``train.mlflow_uri``, else ``sqlite:///<project>/mlflow.db``; artifacts ``<project>/mlruns``);
  health: ``GET /health``. When the tracking URI is a tracking server (``http(s)://``), there is
  nothing to start: its own UI is the one to browse.

Where things go (``<home>`` = ``<project>/.prefect``)::

    <home>/prefect.db          the Prefect server's database
    <home>/logs/<service>.log  each service's output, appended
    <home>/run/<service>.pid   its process id;  <home>/run/<service>.json  pid, start time, URL, command
    <home>/env.sh              the variables a shell needs to talk to these services

``stop`` stops exactly the processes the pid files name, and only if the process with that pid
is still the one started (same creation time): SIGTERM, then its leftover descendants (the
MLflow UI's workers, the flow runs of the serving process) by their own pids, SIGKILL after a
grace period. Nothing is found or killed by name.

Telemetry is off in every process (``config.TELEMETRY_OFF``, ``--analytics-off``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tirelake.config import TELEMETRY_OFF, load_params, project_root
from tirelake.errors import BadInputError, TirelakeError

HOST = "127.0.0.1"
PREFECT_PORT = 4200
MLFLOW_PORT = 5000
SERVICES = ("prefect", "serve", "mlflow")  # start order; stop goes the other way
DEPLOYMENTS = (
    ("tire-force-pipeline", "local"),
    ("ingest-campaign", "local"),
    ("build-features", "local"),
    ("train-models", "local"),
    ("report", "local"),
)
PORT_ENV = {"prefect": "TIRELAKE_PREFECT_PORT", "mlflow": "TIRELAKE_MLFLOW_PORT"}


class ServiceError(TirelakeError):
    """A service did not start (or stop): the message says which, why, and where its log is."""


@dataclass(frozen=True)
class Settings:
    """Where the services live and listen. Build it with :func:`settings`."""

    root: Path
    host: str = HOST
    prefect_port: int = PREFECT_PORT
    mlflow_port: int = MLFLOW_PORT
    tracking_uri: str = ""
    timeout_s: float = 120.0
    poll_s: float | None = None  # PREFECT_RUNNER_POLL_FREQUENCY of the serving process (Prefect: 10 s)
    python: str = sys.executable
    extra_env: dict[str, str] = field(default_factory=dict)

    @property
    def home(self) -> Path:
        return self.root / ".prefect"

    @property
    def log_dir(self) -> Path:
        return self.home / "logs"

    @property
    def run_dir(self) -> Path:
        return self.home / "run"

    @property
    def prefect_url(self) -> str:
        return f"http://{self.host}:{self.prefect_port}"

    @property
    def api_url(self) -> str:
        return f"{self.prefect_url}/api"

    @property
    def mlflow_url(self) -> str:
        return f"http://{self.host}:{self.mlflow_port}"

    @property
    def artifact_root(self) -> Path:
        return self.root / "mlruns"

    @property
    def mlflow_local(self) -> bool:
        """True when the store is a database this machine opens (the UI is ours to start)."""
        return not self.tracking_uri.startswith(("http://", "https://", "databricks"))

    def log(self, name: str) -> Path:
        return self.log_dir / f"{name}.log"

    def url(self, name: str) -> str:
        return {"prefect": self.prefect_url, "serve": self.prefect_url, "mlflow": self.mlflow_url}[name]


def _port(value: int | None, name: str, default: int) -> int:
    if value is not None:
        return int(value)
    env = os.environ.get(PORT_ENV[name])
    if env:
        try:
            return int(env)
        except ValueError:
            raise BadInputError(f"{PORT_ENV[name]}={env!r} is not a port number") from None
    return default


def settings(
    root: Path | None = None,
    *,
    prefect_port: int | None = None,
    mlflow_port: int | None = None,
    host: str = HOST,
    timeout_s: float = 120.0,
    poll_s: float | None = None,
    extra_env: dict[str, str] | None = None,
) -> Settings:
    """The services of the project at ``root`` (default: the project root), ports from the arguments,
    else ``TIRELAKE_PREFECT_PORT`` / ``TIRELAKE_MLFLOW_PORT``, else 4200 / 5000."""
    from tirelake import tracking

    root = (root or project_root()).resolve()
    uri = tracking.tracking_uri(load_params(root).get("train", {}).get("mlflow_uri"), root)
    return Settings(
        root=root,
        host=host,
        prefect_port=_port(prefect_port, "prefect", PREFECT_PORT),
        mlflow_port=_port(mlflow_port, "mlflow", MLFLOW_PORT),
        tracking_uri=uri,
        timeout_s=timeout_s,
        poll_s=poll_s,
        extra_env=dict(extra_env or {}),
    )


# ------------------------------------------------------------------------------------- environment


def client_env(s: Settings) -> dict[str, str]:
    """The variables a process needs to use these services (what ``<home>/env.sh`` exports)."""
    env = {
        **TELEMETRY_OFF,
        "PREFECT_HOME": str(s.home),
        "PREFECT_API_URL": s.api_url,
        "TIRELAKE_ROOT": str(s.root),
        "MLFLOW_TRACKING_URI": s.tracking_uri,
        # the registry lives in the same store; without this, a registry URI inherited from the
        # caller (mlflow.set_registry_uri exports MLFLOW_REGISTRY_URI) would send models elsewhere
        "MLFLOW_REGISTRY_URI": s.tracking_uri,
    }
    if s.mlflow_local:
        env["TIRELAKE_MLFLOW_UI_URL"] = s.mlflow_url
    return env


def _no_proxy(value: str | None) -> str:
    parts = [p for p in (value or "").split(",") if p]
    return ",".join(dict.fromkeys([*parts, "127.0.0.1", "localhost"]))


def service_env(s: Settings) -> dict[str, str]:
    """The environment of the service processes: the caller's, with the services' settings on top."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT__")}
    env.update(client_env(s))
    env.update(
        {
            "PREFECT_SERVER_API_HOST": s.host,
            "PREFECT_SERVER_API_PORT": str(s.prefect_port),
            "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
            # `prefect deployment run --watch` shows the run's logs (a failure's message) only
            # when the server streams logs out; Prefect's default is off.
            "PREFECT_SERVER_LOGS_STREAM_OUT_ENABLED": "true",
            "PREFECT_SERVER_LOGS_STREAM_PUBLISHING_ENABLED": "true",
            "PYTHONUNBUFFERED": "1",
            "NO_PROXY": _no_proxy(env.get("NO_PROXY")),
            "no_proxy": _no_proxy(env.get("no_proxy")),
        }
    )
    env.setdefault("PREFECT_SERVER_DATABASE_CONNECTION_URL", f"sqlite+aiosqlite:///{s.home / 'prefect.db'}")
    # The UI does not need MLflow's job runner (GenAI scorers): without it `mlflow server` is one
    # process fewer (and a handful of huey workers fewer) and starts sooner.
    env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")
    if s.poll_s is not None:
        env["PREFECT_RUNNER_POLL_FREQUENCY"] = str(int(max(1, s.poll_s)))
    env.update(s.extra_env)
    return env


def write_env_file(s: Settings) -> Path:
    """``<home>/env.sh``: ``. .prefect/env.sh`` points ``prefect`` and ``mlflow`` at the services."""
    path = s.home / "env.sh"
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# Written by `tirelake serve`: `. .prefect/env.sh` in a shell to use the local services."]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in client_env(s).items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def command(s: Settings, name: str) -> list[str]:
    """The command line of one service."""
    if name == "prefect":
        return [
            s.python, "-m", "prefect", "server", "start", "--host", s.host, "--port", str(s.prefect_port),
            "--analytics-off", "--no-background",
        ]  # fmt: skip
    if name == "serve":
        return [s.python, "-m", "tirelake.flows.deployments"]
    if name == "mlflow":
        return [
            s.python, "-m", "mlflow", "server", "--backend-store-uri", s.tracking_uri,
            "--default-artifact-root", str(s.artifact_root), "--host", s.host, "--port", str(s.mlflow_port),
            "--workers", "1",
        ]  # fmt: skip
    raise BadInputError(f"unknown service {name!r}: the services are {', '.join(SERVICES)}")


# ------------------------------------------------------------------------------------- health


def _get(url: str, timeout: float = 2.0) -> tuple[int, str]:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # never via a proxy
    try:
        with opener.open(url, timeout=timeout) as response:
            return response.status, response.read().decode("utf-8", "replace")
    except urllib.error.HTTPError as exc:
        return exc.code, ""
    except (urllib.error.URLError, OSError, TimeoutError):
        return 0, ""


def healthy(s: Settings, name: str) -> bool:
    """Does the service answer its health check now?"""
    if name == "prefect":
        code, body = _get(f"{s.api_url}/health")
        return code == 200 and body.strip() == "true"
    if name == "serve":
        return all(_get(f"{s.api_url}/deployments/name/{f}/{d}")[0] == 200 for f, d in DEPLOYMENTS)
    if name == "mlflow":
        code, body = _get(f"{s.mlflow_url}/health")
        return code == 200 and body.strip() == "OK"
    raise BadInputError(f"unknown service {name!r}")


def port_in_use(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.settimeout(0.5)
        return sock.connect_ex((host, port)) == 0


def free_port(host: str = HOST) -> int:
    """A port nothing listens on now (for tests and for a second project on one machine)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


# ------------------------------------------------------------------------------------- pid files


@dataclass
class Record:
    """What the pid file of a started service says."""

    name: str
    pid: int
    create_time: float
    url: str
    log: str
    command: list[str]
    started_at: str

    def process(self):  # -> psutil.Process | None
        """The process, if the pid still names the one we started (not a later one with the same pid)."""
        import psutil

        try:
            proc = psutil.Process(self.pid)
            if abs(proc.create_time() - self.create_time) > 0.05 or proc.status() == psutil.STATUS_ZOMBIE:
                return None
            return proc
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            return None


def _record_paths(s: Settings, name: str) -> tuple[Path, Path]:
    return s.run_dir / f"{name}.pid", s.run_dir / f"{name}.json"


def read_record(s: Settings, name: str) -> Record | None:
    _, meta = _record_paths(s, name)
    try:
        return Record(**json.loads(meta.read_text(encoding="utf-8")))
    except (FileNotFoundError, ValueError, TypeError):
        return None


def _write_record(s: Settings, record: Record) -> None:
    pid_path, meta = _record_paths(s, record.name)
    s.run_dir.mkdir(parents=True, exist_ok=True)
    meta.write_text(json.dumps(asdict(record), indent=2) + "\n", encoding="utf-8")
    pid_path.write_text(f"{record.pid}\n", encoding="utf-8")


def _remove_record(s: Settings, name: str) -> None:
    for path in _record_paths(s, name):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


# ------------------------------------------------------------------------------------- start / stop


@dataclass
class Status:
    name: str
    pid: int | None
    running: bool
    healthy: bool
    url: str
    log: str
    note: str = ""

    def line(self) -> str:
        state = "up" if self.running and self.healthy else ("starting/unhealthy" if self.running else "down")
        pid = f"pid {self.pid}" if self.pid else "no pid"
        return f"{self.name:8} {state:18} {pid:11} {self.url:28} log {self.log}" + (
            f"  ({self.note})" if self.note else ""
        )


def wanted(s: Settings, only: Iterable[str] | None = None) -> list[str]:
    names = list(only or SERVICES)
    for name in names:
        if name not in SERVICES:
            raise BadInputError(f"unknown service {name!r}: the services are {', '.join(SERVICES)}")
    if not s.mlflow_local and "mlflow" in names:
        names.remove("mlflow")
    return [n for n in SERVICES if n in names]


def _tail(path: Path, lines: int = 25) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except FileNotFoundError:
        return "(no log)"
    return "\n".join(text[-lines:])


def _launch(s: Settings, name: str, env: dict[str, str]) -> Record:
    import psutil

    s.log_dir.mkdir(parents=True, exist_ok=True)
    cmd = command(s, name)
    log_path = s.log(name)
    with log_path.open("a", encoding="utf-8") as log:
        log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} starting {name}: {shlex.join(cmd)}\n")
        log.flush()
        proc = subprocess.Popen(
            cmd,
            cwd=s.root,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # like nohup: a closed terminal or a Ctrl-C does not reach it
        )
    record = Record(
        name=name,
        pid=proc.pid,
        create_time=psutil.Process(proc.pid).create_time(),
        url=s.url(name),
        log=str(log_path),
        command=cmd,
        started_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    _write_record(s, record)
    return record


def _wait(s: Settings, record: Record, deadline: float) -> None:
    while time.monotonic() < deadline:
        if record.process() is None:
            raise ServiceError(
                f"the {record.name} service (pid {record.pid}) exited while starting; its log "
                f"{record.log} ends with:\n{_tail(Path(record.log))}"
            )
        if healthy(s, record.name):
            return
        time.sleep(0.5)
    raise ServiceError(
        f"the {record.name} service (pid {record.pid}) did not answer its health check at {record.url} "
        f"within {s.timeout_s:.0f} s; its log {record.log} ends with:\n{_tail(Path(record.log))}"
    )


def start(
    s: Settings, only: Iterable[str] | None = None, echo: Callable[[str], None] = print
) -> list[Status]:
    """Start the services that are not running, wait for each health check, print the URLs.

    On a failure, the processes this call started are stopped again (by pid) and a ServiceError
    says which service failed, with the end of its log.
    """
    names = wanted(s, only)
    env = service_env(s)
    s.home.mkdir(parents=True, exist_ok=True)
    started: list[Record] = []
    records: dict[str, Record] = {}
    ports = {"prefect": s.prefect_port, "mlflow": s.mlflow_port}
    try:
        for name in names:
            existing = read_record(s, name)
            if existing is not None and existing.process() is not None:
                echo(f"{name}: already running (pid {existing.pid})")
                records[name] = existing
                continue
            _remove_record(s, name)
            if name in ports and port_in_use(s.host, ports[name]):
                option = {"prefect": "--prefect-port", "mlflow": "--mlflow-port"}[name]
                raise BadInputError(
                    f"port {ports[name]} on {s.host} is taken by another program, so the {name} service "
                    f"cannot listen there: stop that program or pass {option} (or set {PORT_ENV[name]})"
                )
        # The server and the UI start side by side; the serving process needs the server first.
        deadline = time.monotonic() + s.timeout_s
        for name in ("prefect", "mlflow"):
            if name in names and name not in records:
                records[name] = _launch(s, name, env)
                started.append(records[name])
                echo(f"{name}: started (pid {records[name].pid}), waiting for {records[name].url} …")
        if "prefect" in records:
            _wait(s, records["prefect"], deadline)
        if "serve" in names and "serve" not in records:
            if "prefect" not in records and not healthy(s, "prefect"):
                raise ServiceError(
                    f"the serving process needs the Prefect server at {s.api_url}: start it first"
                )
            records["serve"] = _launch(s, "serve", env)
            started.append(records["serve"])
            echo(f"serve: started (pid {records['serve'].pid}), waiting for the deployments …")
        for name in ("serve", "mlflow"):
            if name in records:
                _wait(s, records[name], deadline)
    except BaseException:
        for record in reversed(started):
            _stop_record(s, record, echo=lambda _line: None)
        raise
    env_file = write_env_file(s)
    statuses = status(s, names)
    for st in statuses:
        echo(st.line())
    if "prefect" in names:
        echo(f"Prefect UI:  {s.prefect_url}")
    if s.mlflow_local and "mlflow" in names:
        echo(f"MLflow UI:   {s.mlflow_url}  (store {s.tracking_uri})")
    elif not s.mlflow_local:
        echo(f"MLflow:      {s.tracking_uri}  (a tracking server: browse its own UI)")
    echo(f"Logs:        {s.log_dir}/   pid files: {s.run_dir}/")
    if "serve" in names:
        echo(
            f"In a shell:  . {env_file}   then   prefect deployment run 'tire-force-pipeline/local' "
            "-p campaign=<campaign folder> --watch"
        )
    return statuses


def _terminate(procs: list[Any], grace_s: float) -> list[Any]:
    import psutil

    for proc in procs:
        with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied):
            proc.send_signal(signal.SIGTERM)
    _, alive = psutil.wait_procs(procs, timeout=grace_s)
    return alive


def _stop_record(s: Settings, record: Record, echo: Callable[[str], None], grace_s: float = 20.0) -> bool:
    """Stop one started service and whatever it started itself; True if it was running."""
    import psutil

    proc = record.process()
    if proc is None:
        _remove_record(s, record.name)
        return False
    try:
        descendants = proc.children(recursive=True)
    except psutil.NoSuchProcess:
        descendants = []
    alive = _terminate([proc], grace_s)  # the service first: it stops its own children cleanly
    leftovers = [p for p in descendants if p.is_running()]
    alive += _terminate(leftovers, 5.0) if leftovers else []
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied):
            p.kill()
    psutil.wait_procs(alive, timeout=5.0)
    _remove_record(s, record.name)
    echo(
        f"{record.name}: stopped (pid {record.pid}"
        + (f" and {len(descendants)} child processes)" if descendants else ")")
    )
    return True


def stop(s: Settings, only: Iterable[str] | None = None, echo: Callable[[str], None] = print) -> list[str]:
    """Stop the services the pid files name (mlflow, serve, then prefect); the names of those stopped."""
    stopped = []
    for name in reversed(wanted(s, only) if only else list(SERVICES)):
        record = read_record(s, name)
        if record is None:
            continue
        if _stop_record(s, record, echo):
            stopped.append(name)
        else:
            echo(f"{name}: was not running (pid {record.pid} is gone); pid file removed")
    if not stopped:
        echo(f"nothing to stop: no service of {s.root} is running")
    return stopped


def _as_started(s: Settings, name: str, record: Record) -> Settings:
    """The settings with the port the service was started on (``serve --prefect-port …``), from its record."""
    from dataclasses import replace
    from urllib.parse import urlparse

    port = urlparse(record.url).port
    if port is None:
        return s
    if name in ("prefect", "serve"):
        return replace(s, prefect_port=port)
    return replace(s, mlflow_port=port) if name == "mlflow" else s


def status(s: Settings, only: Iterable[str] | None = None) -> list[Status]:
    """Each service: its pid, whether that process is still ours and alive, whether it answers."""
    out = []
    for name in wanted(s, only) if only else wanted(s):
        record = read_record(s, name)
        proc = record.process() if record else None
        running = proc is not None
        where = _as_started(s, name, record) if running and record else s
        out.append(
            Status(
                name=name,
                pid=record.pid if record else None,
                running=running,
                healthy=running and healthy(where, name),
                url=where.url(name),
                log=str(s.log(name)),
                note="" if running or record is None else "stale pid file",
            )
        )
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m tirelake.flows.services start|stop|status`` (the CLI's ``tirelake serve`` is the same)."""
    import argparse

    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    parser = argparse.ArgumentParser(prog="python -m tirelake.flows.services")
    parser.add_argument("action", choices=("start", "stop", "status"))
    parser.add_argument("--prefect-port", type=int)
    parser.add_argument("--mlflow-port", type=int)
    parser.add_argument("--timeout", type=float, default=120.0)
    args = parser.parse_args(argv)
    s = settings(prefect_port=args.prefect_port, mlflow_port=args.mlflow_port, timeout_s=args.timeout)
    try:
        if args.action == "start":
            start(s)
        elif args.action == "stop":
            stop(s)
        else:
            states = status(s)
            for st in states:
                print(st.line())
            return 0 if all(st.running and st.healthy for st in states) else 1
    except TirelakeError as exc:
        print(f"tirelake: error: {exc}", file=sys.stderr)
        return exc.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "DEPLOYMENTS",
    "HOST",
    "MLFLOW_PORT",
    "PREFECT_PORT",
    "SERVICES",
    "Record",
    "ServiceError",
    "Settings",
    "Status",
    "client_env",
    "command",
    "free_port",
    "healthy",
    "port_in_use",
    "read_record",
    "service_env",
    "settings",
    "start",
    "status",
    "stop",
    "write_env_file",
]
