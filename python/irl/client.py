"""A Python client of the irl service: what the `irl` CLI's submit, jobs,
watch, cancel and export do.

    from irl.client import Client
    client = Client("http://127.0.0.1:50051", token=None)
    job_id = client.submit("examples/gail-cartpole.toml")     # demos from [demos] path
    for info in client.watch(job_id):
        print(info.state_name, info.progress.iteration, info.progress.normalized_return)
    client.export(job_id, "out/")

Errors are `IrlError`s carrying the gRPC status code and, for a refused job
file, the field the server named (`err.field == "ppo.learning_rate"`).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Union

import grpc

from . import _channel
from .v1 import irl_pb2 as pb
from .v1 import irl_pb2_grpc as rpc

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

STATE_NAMES = {
    pb.JOB_STATE_QUEUED: "queued",
    pb.JOB_STATE_RUNNING: "running",
    pb.JOB_STATE_SUCCEEDED: "succeeded",
    pb.JOB_STATE_FAILED: "failed",
    pb.JOB_STATE_CANCELLED: "cancelled",
}
FINAL_STATES = (pb.JOB_STATE_SUCCEEDED, pb.JOB_STATE_FAILED, pb.JOB_STATE_CANCELLED)
# Tables the CLI reads and the server does not: they tell `irl run` how to
# make the demonstrations.
CLIENT_TABLES = ("expert", "pilot")


class IrlError(Exception):
    """A call the server refused, or a job file this client cannot send."""

    def __init__(self, message: str, code: Optional[grpc.StatusCode] = None, field: Optional[str] = None):
        super().__init__(message)
        self.code, self.field, self.message = code, field, message

    @staticmethod
    def of(error: grpc.RpcError) -> "IrlError":
        code, details = error.code(), error.details() or ""
        field = None
        if code == grpc.StatusCode.INVALID_ARGUMENT and ": " in details:
            head = details.split(": ", 1)[0]
            field = head if " " not in head else None
        return IrlError(f"{code.name}: {details}", code=code, field=field)


def state_name(state: int) -> str:
    return STATE_NAMES.get(state, "unknown")


Job = Union[str, Path, Dict[str, Any]]


class Client:
    def __init__(self, server: str = "http://127.0.0.1:50051", token: Optional[str] = None, token_file=None, tls_ca=None):
        self.server = server
        self._metadata = _channel.metadata(_channel.read_token(token, token_file))
        self._channel = _channel.channel(server, tls_ca=tls_ca)
        self._jobs = rpc.JobServiceStub(self._channel)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *_) -> None:
        self.close()

    def _call(self, method, request, **kw):
        try:
            return method(request, metadata=self._metadata, **kw)
        except grpc.RpcError as e:
            raise IrlError.of(e) from None

    # ------------------------------------------------------------ jobs --
    def submit(self, job: Job, demos: Union[None, bytes, str, Path] = None, env_model: Union[None, bytes, str, Path] = None) -> str:
        """Submits a job: a TOML file's path, TOML text, or a dict of its
        tables. Demonstrations: bytes or a file; without them, a job file's
        `[demos] path` is read relative to the file. Returns the job id."""
        toml_text, base = _job_text(job)
        tables = tomllib.loads(toml_text)
        for table in CLIENT_TABLES:
            if table in tables:
                raise IrlError(
                    f"{table}: the [{table}] table tells the irl CLI (irl run) how to make demonstrations; "
                    "the service does not read it: record them and pass demos=..., or use `irl run`",
                    field=table,
                )
        if demos is None and "demos" in tables and "path" in tables["demos"]:
            path = Path(tables["demos"]["path"])
            demos = path if path.is_absolute() or base is None else base / path
            if not Path(demos).exists():
                raise IrlError(f"demos.path: cannot read {demos}: no such file", field="demos.path")
        request = pb.SubmitJobRequest(spec_toml=toml_text, demos=_bytes_of(demos), env_model=_bytes_of(env_model))
        return self._call(self._jobs.SubmitJob, request).job_id

    def get(self, job_id: str) -> pb.JobInfo:
        return self._call(self._jobs.GetJob, pb.GetJobRequest(job_id=job_id))

    def list(self) -> List[pb.JobInfo]:
        return list(self._call(self._jobs.ListJobs, pb.ListJobsRequest()).jobs)

    def workers(self) -> List[pb.WorkerStatus]:
        """The rollout workers connected now."""
        return list(self._call(self._jobs.ListWorkers, pb.ListWorkersRequest()).workers)

    def metrics(self, job_id: str, offset: int = 0) -> pb.GetMetricsResponse:
        """metrics.csv of a job as it grows: from `offset` (0: the header and
        every row), whole lines; pass `next_offset` back for the rows since."""
        return self._call(self._jobs.GetMetrics, pb.GetMetricsRequest(job_id=job_id, offset=offset))

    def plot(self, job_id: str, kind: str = "curves", x: str = "", y: str = "", fix: Sequence[str] = ()) -> bytes:
        """A PNG of a job, drawn by the server: kind "curves" or "reward"
        (the learned reward over inputs x and y, the others fixed by `fix`,
        "s2=0.5")."""
        kinds = {"curves": pb.PLOT_KIND_CURVES, "reward": pb.PLOT_KIND_REWARD}
        if kind not in kinds:
            raise IrlError(f"kind: 'curves' or 'reward', not {kind!r}", field="kind")
        request = pb.RenderPlotRequest(job_id=job_id, kind=kinds[kind], x=x, y=y, fix=list(fix))
        return self._call(self._jobs.RenderPlot, request).png

    def cancel(self, job_id: str) -> pb.JobInfo:
        return self._call(self._jobs.CancelJob, pb.CancelJobRequest(job_id=job_id))

    def watch(self, job_id: str, reconnect_seconds: float = 60.0) -> Iterator[pb.JobInfo]:
        """The job now, then each change until it ends. A server that goes
        away (a restart) is waited for up to `reconnect_seconds`."""
        lost_at = None
        while True:
            try:
                for info in self._jobs.WatchJob(pb.WatchJobRequest(job_id=job_id), metadata=self._metadata):
                    lost_at = None
                    yield info
                    if info.state in FINAL_STATES:
                        return
                info = self.get(job_id)
                if info.state in FINAL_STATES:
                    yield info
                    return
            except grpc.RpcError as e:
                if e.code() != grpc.StatusCode.UNAVAILABLE:
                    raise IrlError.of(e) from None
                lost_at = lost_at or time.monotonic()
                if time.monotonic() - lost_at > reconnect_seconds:
                    raise IrlError.of(e) from None
                time.sleep(0.5)

    def wait(self, job_id: str) -> pb.JobInfo:
        """Watches a job to its end; returns its last state."""
        last = None
        for last in self.watch(job_id):
            pass
        return last

    def export(self, job_id: str, out: Union[str, Path]) -> List[Path]:
        """Writes a job's artifacts (policy, reward, summary, metrics, spec)
        into the folder `out`; returns the files written."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files: Dict[str, Any] = {}
        try:
            for chunk in self._jobs.GetArtifacts(pb.GetArtifactsRequest(job_id=job_id), metadata=self._metadata):
                name = Path(chunk.file_name).name
                if name != chunk.file_name or name in ("", ".", ".."):
                    raise IrlError(f"the server sent a file name {chunk.file_name!r} outside the folder")
                if name not in files:
                    files[name] = open(out / (name + ".part"), "wb")
                files[name].write(chunk.data)
        except grpc.RpcError as e:
            raise IrlError.of(e) from None
        finally:
            for f in files.values():
                f.close()
        written = []
        for name in files:
            (out / (name + ".part")).replace(out / name)
            written.append(out / name)
        return written


def _job_text(job: Job):
    """(TOML text, the folder relative paths are read from)."""
    if isinstance(job, dict):
        return to_toml(job), None
    if isinstance(job, Path) or (isinstance(job, str) and "\n" not in job and job.endswith(".toml")):
        path = Path(job)
        try:
            return path.read_text(), path.resolve().parent
        except OSError as e:
            raise IrlError(f"cannot read the job file {path}: {e.strerror}") from None
    return str(job), None


def _bytes_of(value) -> bytes:
    if value is None:
        return b""
    if isinstance(value, (bytes, bytearray)):
        return bytes(value)
    return Path(value).read_bytes()


# -------------------------------------------------------------- TOML --
def to_toml(tables: Dict[str, Any]) -> str:
    """A job given as a dict, as TOML: scalars first, then each table
    (nested tables as [a.b])."""
    lines: List[str] = []
    _write_table(lines, [], tables)
    return "\n".join(lines) + "\n"


def _write_table(lines: List[str], path: List[str], table: Dict[str, Any]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict) or _inline(v)}
    if path and scalars:
        lines.append(f"[{'.'.join(path)}]")
    for key, value in scalars.items():
        lines.append(f"{key} = {_value(value)}")
    for key, value in table.items():
        if isinstance(value, dict) and not _inline(value):
            _write_table(lines, path + [key], value)


def _inline(table: Dict[str, Any]) -> bool:
    # Spaces ({type = "box", low = [...]}) are written inline.
    return "type" in table


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int,)) and not isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_value(v)}" for k, v in value.items()) + " }"
    if value is None:
        raise ValueError("TOML has no null: leave the key out")
    raise ValueError(f"{type(value).__name__} cannot go in a job file")
