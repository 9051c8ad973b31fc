"""A Python client of the irl service: what the `irl` CLI's submit, jobs,
watch, cancel and export do. A two-iteration PPO job on CartPole, watched
to its end and exported (the examples of irl's docstrings run in its test
suite, against a server and a worker of its own):

    >>> from irl import Client, IrlError, state_name
    >>> client = Client()  # the server of $IRL_SERVER, else http://127.0.0.1:50051
    >>> job = {"algo": "rl", "seed": 1, "env": {"id": "CartPole-v1"},
    ...        "rollout": {"num_envs": 2, "steps_per_env": 64, "envs_per_task": 2},
    ...        "train": {"max_iterations": 2},
    ...        "eval": {"episodes": 2, "final_episodes": 2, "random_episodes": 2}}
    >>> job_id = client.submit(job)  # a dict of the tables, a job file's path, or TOML text
    >>> for info in client.watch(job_id):  # the job now, then each change until it ends
    ...     last = info
    >>> state_name(last.state), last.progress.iteration
    ('succeeded', 2)
    >>> files = client.export(job_id, "ppo-cartpole")  # into a new folder, or one of this job's
    >>> "policy.safetensors" in [f.name for f in files]
    True
    >>> state_name(client.cancel(job_id).state)  # it had ended: nothing to cancel
    'succeeded'

Errors are `IrlError`s carrying the gRPC status code and, for a refused job
file, the field the server named:

    >>> try:
    ...     client.submit(dict(job, rollout={"num_envs": 0}))
    ... except IrlError as e:
    ...     print(e.code.name, e.field)
    INVALID_ARGUMENT rollout.num_envs

A job file with an `[expert]` table (examples/gail-cartpole.toml) is for
`irl run`, which trains the expert and records the demos first; this
client refuses it, naming the table. Submit an imitation job with the
demos it learns from instead: `submit(job, demos="demos.safetensors")`
(irl.demos writes them from numpy arrays), or let a job file's
`[demos] path` name them.
"""

from __future__ import annotations

import json
import os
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


DEFAULT_SERVER = "http://127.0.0.1:50051"


class Client:
    """A connection to an irl server: `server` is an http:// or https://
    URL (None: $IRL_SERVER, as the CLI reads it, else DEFAULT_SERVER);
    `token` or `token_file` the client token of a server that wants one;
    `tls_ca` the CA file that signed an https:// server's certificate."""

    def __init__(self, server: Optional[str] = None, token: Optional[str] = None, token_file=None, tls_ca=None):
        self.server = server or os.environ.get("IRL_SERVER") or DEFAULT_SERVER
        self._metadata = _channel.metadata(_channel.read_token(token, token_file))
        self._channel = _channel.channel(self.server, tls_ca=tls_ca)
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
    def submit(self, job: Job, demos: Union[None, bytes, str, Path] = None, env_model: Union[None, bytes, str, Path] = None,
               reward: Union[None, bytes, str, Path] = None) -> str:
        """Submits a job: a TOML file's path, TOML text, or a dict of its
        tables. Demonstrations: bytes or a file; without them, a job file's
        `[demos] path` is read relative to the file. An rl job's reward file
        (`[reward] path`) likewise: `reward`, or the path. Returns the job id."""
        toml_text, base = _job_text(job)
        tables = tomllib.loads(toml_text)
        for table in CLIENT_TABLES:
            if table in tables:
                raise IrlError(
                    f"{table}: the [{table}] table tells the irl CLI (irl run) how to make demonstrations; "
                    "the service does not read it: record them and pass demos=..., or use `irl run`",
                    field=table,
                )
        if demos is None:
            demos = _file_of(tables, "demos", base)
        if reward is None:
            reward = _file_of(tables, "reward", base)
        # UploadJob: the sizes first (a server refuses an upload over its
        # limit before it is sent), then the bytes in chunks, read from the
        # files as they go; a server older than UploadJob gets SubmitJob.
        try:
            return self._jobs.UploadJob(_upload_messages(toml_text, demos, env_model, reward), metadata=self._metadata).job_id
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.UNIMPLEMENTED:
                raise IrlError.of(e) from None
        request = pb.SubmitJobRequest(spec_toml=toml_text, demos=_bytes_of(demos), env_model=_bytes_of(env_model), reward=_bytes_of(reward))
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
        """Asks the server to stop a job; returns the job as the server then
        has it (a running job's state turns to cancelled once its training
        stops: `wait` for it). A job that had already ended is no error:
        nothing changes and the JobInfo returned says its final state
        (succeeded, failed or cancelled), as `irl cancel` says "had already
        ended"."""
        return self._call(self._jobs.CancelJob, pb.CancelJobRequest(job_id=job_id))

    def watch(self, job_id: str, reconnect_seconds: float = 60.0) -> Iterator[pb.JobInfo]:
        """The job now, then each change until it ends (each update once).
        A server that goes away (a restart) is waited for up to
        `reconnect_seconds`."""
        lost_at, last = None, None
        while True:
            try:
                # A new stream starts with the job as it is, which is the
                # last update yielded when nothing changed while it was away.
                for info in self._jobs.WatchJob(pb.WatchJobRequest(job_id=job_id), metadata=self._metadata):
                    lost_at = None
                    if info != last:
                        last = info
                        yield info
                    if info.state in FINAL_STATES:
                        return
                # The stream ended without a final state: a server shutting
                # down ends its streams cleanly. Asked raw (not through
                # get(), which raises IrlError), a server already gone is
                # UNAVAILABLE and waited for below.
                info = self._jobs.GetJob(pb.GetJobRequest(job_id=job_id), metadata=self._metadata)
                if info.state in FINAL_STATES:
                    if info != last:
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
        into the folder `out`; returns the files written. As `irl export`,
        it marks the folder as this job's (a `.irl-job` file naming the job
        and its server) and refuses a folder that holds anything else (the
        export of another job, whose files would mix with this one's, or
        other files): export each job into its own folder."""
        out = Path(out)
        _check_export_folder(out, job_id, self.server)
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
        (out / EXPORT_MARKER).write_text(_export_mark(job_id, self.server) + "\n")
        return written


# The file an export leaves in its folder, naming the job exported (as
# client/src/remote.rs's EXPORT_MARKER).
EXPORT_MARKER = ".irl-job"


def _export_mark(job_id: str, server: str) -> str:
    # Job ids restart with each data directory: a job is its id and its server.
    return f"{job_id} from {server if '://' in server else 'http://' + server}"


def _check_export_folder(out: Path, job_id: str, server: str) -> None:
    """The rule of `irl export --out` (client/src/remote.rs
    check_export_folder): a folder that is not there, is empty, or holds an
    earlier export of the same job of the same server."""
    try:
        if not any(out.iterdir()):
            return
    except (FileNotFoundError, NotADirectoryError):
        return
    this = _export_mark(job_id, server)
    try:
        holder = (out / EXPORT_MARKER).read_text().strip()
    except OSError:
        holder = _summary_job(out)
        # Folders exported before the mark existed say their job in summary.json.
        holder = this if holder == job_id else holder
    if holder == this:
        return
    if holder is not None:
        raise IrlError(f"out {out}: it holds the export of {holder}; export each job into its own folder", field="out")
    raise IrlError(f"out {out}: it holds other files; export into a new or empty folder", field="out")


def _summary_job(out: Path) -> Optional[str]:
    try:
        job = json.loads((out / "summary.json").read_bytes()).get("job_id")
    except (OSError, ValueError, AttributeError):
        return None
    return job if isinstance(job, str) else None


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


# Bytes of an upload per UploadJob message: under the smallest message limit
# a server may have (irl-server --max-message-mb 1).
_UPLOAD_CHUNK = 256 << 10


def _size_of(value) -> int:
    if value is None:
        return 0
    if isinstance(value, (bytes, bytearray)):
        return len(value)
    return Path(value).stat().st_size


def _chunks_of(value):
    """An upload's bytes, a chunk at a time (a file is read as it is sent)."""
    if value is None:
        return
    if isinstance(value, (bytes, bytearray)):
        for start in range(0, len(value), _UPLOAD_CHUNK):
            yield bytes(value[start : start + _UPLOAD_CHUNK])
        return
    with open(value, "rb") as f:
        while chunk := f.read(_UPLOAD_CHUNK):
            yield chunk


def _file_of(tables: Dict[str, Any], table: str, base: Optional[Path]) -> Optional[Path]:
    """A job file's `[table] path`, relative to the file; IrlError naming
    the field if it does not exist."""
    if table not in tables or "path" not in tables[table]:
        return None
    path = Path(tables[table]["path"])
    path = path if path.is_absolute() or base is None else base / path
    if not path.exists():
        raise IrlError(f"{table}.path: cannot read {path}: no such file", field=f"{table}.path")
    return path


def _upload_messages(toml_text: str, demos, env_model, reward):
    """UploadJob's messages: the job file and the sizes, then the demos',
    the model's and the reward's bytes."""
    yield pb.UploadJobRequest(spec_toml=toml_text, demos_bytes=_size_of(demos), env_model_bytes=_size_of(env_model),
                              reward_bytes=_size_of(reward))
    for value in (demos, env_model, reward):
        for chunk in _chunks_of(value):
            yield pb.UploadJobRequest(data=chunk)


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
