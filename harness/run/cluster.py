"""Suites on Dask distributed: ``hil suite FILE --cluster tcp://HOST:PORT`` and ``hil worker``.

Why Dask and not Ray: distributed is pure Python (pip installs it on any lab PC; Ray brings a C++ core, its
own object store and a GCS process per cluster), has *worker resources* (an arm is ``arm-fr3=1``: the
scheduler gives each such task to a worker that has one, one at a time per unit) and reruns a task whose
worker died (``distributed.scheduler.allowed-failures``), and it comes with its own ``dask scheduler`` and
``dask worker`` CLIs, so ``hil worker`` only adds the arms to distributed's worker and either starts one.

A task is ``run_task``: it writes the job's scenario (sent as text: a worker need not share a filesystem
with the client) into a temporary folder, calls ``run_job`` there (the same ``python -m harness.run.worker``
subprocess a local job runs), and returns the ``JobResult`` with the folder's files as a tar archive, which
the client unpacks under ``OUT/runs`` and ``OUT/jobs``. Why transfer, not a shared filesystem: the machine
that owns an arm is often a real-time PC on the robot's network with its own disk, and nothing here can
assume NFS; a run folder is a few MB. Files the scenario names (a learned model) are read by absolute path,
so every worker needs the project checkout at the same path (the client sends anchored paths).

A worker's arms: ``hil worker --arm fr3=IP`` (repeatable) sets the resource ``arm-fr3=<count>`` and
``$HIL_ARMS`` (``fr3=IP1,fr3=IP2``), from which a task takes a free address (``ArmPool``); ``dask worker
--resources arm-fr3=1`` with ``HIL_ARMS=fr3=IP`` in its environment is the same thing. One worker process
per ``hil worker`` (no nanny): the resources belong to exactly one process, and a SIGKILL of it takes its
runs with it (the job's subprocess gets the kernel's parent-death SIGTERM), so the scheduler reruns them.

Attempts: each task start is an event on the scheduler (``ATTEMPT_TOPIC``), so the client counts starts per
job and the report marks a rerun. A suite's stop request is a distributed ``Event`` the tasks watch; their
runs stop in order like local ones. The scheduler gone: ``ClusterError`` after the report of what finished.
"""

from __future__ import annotations

import io
import logging
import os
import shutil
import socket
import tarfile
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import yaml

from harness.contract.errors import ClusterError, SuiteError
from harness.evaluate.results import JobResult
from harness.run.executor import ArmPool, Workers, arm_of, missing_arms, parse_arms, run_job
from harness.run.suite import Job, read_scenario_data

ENV_ARMS = "HIL_ARMS"
ATTEMPT_TOPIC = "hil-job-start"
CONNECT_TIMEOUT_S = 10.0
NO_WORKERS_S = 120.0  # a suite whose scheduler has had no worker this long gives up (kept results, --resume)


def arm_resource(kind: str) -> str:
    return f"arm-{kind}"


def arms_env(arms: dict[str, list[str]]) -> str:
    return ",".join(f"{kind}={ip}" for kind, ips in sorted(arms.items()) for ip in ips)


def check_reachable(address: str) -> None:
    """A one-line ClusterError unless something listens at ``address`` (tcp://HOST:PORT), within seconds."""
    u = urlparse(address if "://" in address else f"tcp://{address}")
    try:
        port = u.port  # urlparse raises for a port out of 0..65535 or not a number, on first reading
    except ValueError:
        raise ClusterError(f"scheduler address {address!r}: the port is not a number in 1..65535") from None
    if u.scheme not in ("tcp", "tls") or not u.hostname or not port:
        raise ClusterError(f"scheduler address {address!r}: expected tcp://HOST:PORT")
    try:
        with socket.create_connection((u.hostname, port), timeout=CONNECT_TIMEOUT_S / 2):
            pass
    except OSError as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {exc.strerror or exc}") from None


# ------------------------------------------------------------------ on the worker

_POOL: ArmPool | None = None
_POOL_LOCK = threading.Lock()


def _worker_arms() -> ArmPool:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            text = os.environ.get(ENV_ARMS, "")
            _POOL = ArmPool(parse_arms([s for s in text.split(",") if s.strip()]))
        return _POOL


def _pack(root: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for part in ("runs", "jobs"):
            if (root / part).exists():
                tar.add(root / part, arcname=part)
    return buf.getvalue()


def run_task(job: Job, scenario_text: str, suite_id: str) -> dict[str, Any]:
    """One job on a Dask worker: the same ``run_job`` as a local suite, in a temporary folder sent back."""
    from distributed import Event, get_worker

    w = get_worker()
    name = str(w.name) if w.name is not None else w.address
    w.log_event(ATTEMPT_TOPIC, {"suite": suite_id, "job": job.id, "worker": name})
    with tempfile.TemporaryDirectory(prefix="hil-job-") as tmp:
        root = Path(tmp).resolve()
        scenario = root / "scenarios" / job.scenario_path.name
        scenario.parent.mkdir()
        scenario.write_text(scenario_text)
        workers = Workers()
        answer: dict[str, JobResult] = {}

        def run() -> None:
            with _worker_arms().take(arm_of(job)) as ip:
                answer["r"] = run_job(replace(job, scenario_path=scenario), root, workers, robot_ip=ip)

        # the suite's stop request, polled from this thread: a distributed Event works only in the task's own
        # thread (its client is found from the thread's context), so the run goes to a thread instead
        stop = Event(f"hil-stop-{suite_id}")
        if stop.is_set():  # queued on this worker before the stop: not run, like a local job not yet started
            workers.stopping.set()
        runner = threading.Thread(target=run, daemon=True)
        runner.start()
        while runner.is_alive():
            try:
                if stop.wait(1.0):
                    workers.stop_all()
                    break
            except Exception:  # the scheduler is gone: the run goes on, its result has nowhere to go anyway
                runner.join(1.0)
        runner.join()
        if "r" not in answer:
            raise RuntimeError(f"job {job.id}: run_job ended without a result")  # its traceback is on the worker
        r = answer["r"]
        r.worker = name
        return {"result": asdict(r), "root": str(root), "files": _pack(root)}


# ------------------------------------------------------------------ on the client


def _moved(path: str | None, mapping: dict[str, str]) -> str | None:
    if not path:
        return path
    for old, new in mapping.items():
        if path == old or path.startswith(old + os.sep):
            return new + path[len(old):]
    return path


def unpack(answer: dict[str, Any], out: Path) -> JobResult:
    """A task's answer: its files under ``out`` (runs/NAME, renamed if NAME is taken; jobs/), and its result
    with the paths pointing there."""
    staging = Path(tempfile.mkdtemp(prefix=".incoming-", dir=out))
    try:
        with tarfile.open(fileobj=io.BytesIO(answer["files"]), mode="r:gz") as tar:
            tar.extractall(staging, filter="data")
        root = answer["root"]
        mapping: dict[str, str] = {}
        if (staging / "runs").is_dir():
            (out / "runs").mkdir(exist_ok=True)
            for d in sorted((staging / "runs").iterdir()):
                dest, n = out / "runs" / d.name, 1
                while dest.exists():  # two workers may name a run alike in the same second
                    n += 1
                    dest = out / "runs" / f"{d.name}~{n}"
                shutil.move(str(d), dest)
                mapping[os.path.join(root, "runs", d.name)] = str(dest.resolve())
        (out / "jobs").mkdir(exist_ok=True)
        for f in sorted((staging / "jobs").iterdir()) if (staging / "jobs").is_dir() else []:
            shutil.move(str(f), out / "jobs" / f.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    r = JobResult.from_dict(answer["result"])
    r.run_dir, r.log_path, r.plot_path = (_moved(p, mapping) for p in (r.run_dir, r.log_path, r.plot_path))
    return r


class ClusterRun:
    """A suite's connection to a Dask scheduler: submit jobs, yield their results as they finish."""

    def __init__(self, address: str, *, no_workers_s: float = NO_WORKERS_S) -> None:
        check_reachable(address)
        from distributed import Client

        # a lost scheduler is reported once, as a ClusterError; distributed's own tracebacks would bury it
        for name in ["distributed", *[n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]]:
            logging.getLogger(name).setLevel(logging.CRITICAL)  # dask's config gives some their own level
        self.address, self.no_workers_s = address, no_workers_s
        self.suite_id = uuid.uuid4().hex[:12]
        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"cannot connect to the Dask scheduler at {address}: {exc}") from None
        self.workers = self.client.scheduler_info(n_workers=-1)["workers"]
        self.nthreads = max(1, sum(int(w.get("nthreads", 1)) for w in self.workers.values()))

    def _arms_on_workers(self) -> dict[str, float]:
        have: dict[str, float] = {}
        for w in self.workers.values():
            for k, v in (w.get("resources") or {}).items():
                have[k] = have.get(k, 0.0) + float(v)
        return have

    def check_arms(self, todo: list[Job]) -> None:
        """Fail before anything runs when a job needs an arm that no worker of the scheduler has."""
        have = {k[len("arm-"):] for k, v in self._arms_on_workers().items() if k.startswith("arm-") and v >= 1}
        if not self.workers:
            raise SuiteError(f"the Dask scheduler at {self.address} has no workers (start one: hil worker "
                             f"--scheduler {self.address})")
        missing_arms(todo, have, f"no worker of the scheduler at {self.address}",
                      f"start a worker that owns one: hil worker --scheduler {self.address} --arm NAME=ROBOT_IP")

    def attempts(self) -> dict[str, list[str]]:
        """Per job id, the workers that started it (in order), from the scheduler's events."""
        seen: dict[str, list[str]] = {}
        for _t, ev in self.client.get_events(ATTEMPT_TOPIC):
            if isinstance(ev, dict) and ev.get("suite") == self.suite_id:
                seen.setdefault(ev["job"], []).append(ev["worker"])
        return seen

    def results(self, todo: list[Job], out: Path,
                interrupt: threading.Event | None) -> Iterator[tuple[Job, JobResult]]:
        from distributed import Event

        self.check_arms(todo)
        stop = Event(f"hil-stop-{self.suite_id}", client=self.client)
        futures: dict[Any, Job] = {}
        for j in todo:
            if j.error:  # did not validate: nothing to run anywhere
                yield j, run_job(j, out)
                continue
            futures[self._submit(j)] = j
        stopping = threading.Event()
        lost: list[str] = []  # why the watch gave the suite up (no workers left), for the loop below
        watcher = threading.Thread(target=self._watch, args=(futures, stop, stopping, lost, interrupt), daemon=True)
        watcher.start()
        try:
            yield from self._collected(futures, out, lost, interrupt)
        except OSError as exc:
            raise ClusterError(f"lost the Dask scheduler at {self.address}: {exc}") from None
        finally:
            stopping.set()

    def _submit(self, j: Job):
        """The future of one job on the cluster (an arm's scenario asks for that arm's resource)."""
        kind = arm_of(j)
        # anchored: the files a scenario names are absolute paths, valid wherever the checkout is alike
        text = yaml.safe_dump(read_scenario_data(j.scenario_path, j.id), sort_keys=False)
        return self.client.submit(run_task, j, text, self.suite_id, key=f"hil-{j.id}-{self.suite_id}",
                                  resources={arm_resource(kind): 1} if kind else None, pure=False, retries=0)

    def _watch(self, futures: dict, stop, stopping: threading.Event, lost: list[str],
               interrupt: threading.Event | None) -> None:
        """Relays a stop request to the tasks; gives up when the scheduler has had no worker for
        ``no_workers_s`` (its tasks would wait for one forever), saying why in ``lost``."""
        alone_since: float | None = None
        checked = 0.0
        while not stopping.wait(0.2):
            if interrupt is not None and interrupt.is_set():
                stop.set()
                running = {k for keys in self.client.processing().values() for k in keys}
                self.client.cancel([f for f in futures if f.key not in running and not f.done()])
                return
            now = time.monotonic()
            if now - checked < 1.0:
                continue
            checked = now
            try:
                n = len(self.client.scheduler_info(n_workers=-1)["workers"])
            except Exception:
                continue  # the scheduler itself is gone: the loop below hears of it
            alone_since = None if n else (alone_since or now)
            if alone_since is not None and now - alone_since >= self.no_workers_s:
                lost.append(f"no worker has been connected to the Dask scheduler at {self.address} for "
                            f"{self.no_workers_s:.0f} s")
                self.client.cancel([f for f in futures if not f.done()])
                return

    def _collected(self, futures: dict, out: Path, lost: list[str],
                   interrupt: threading.Event | None) -> Iterator[tuple[Job, JobResult]]:
        """Each job's result as its future completes: a task that raised is the job's error result; a cancelled
        one is the suite stopped (skipped) or the cluster lost (ClusterError)."""
        from distributed import as_completed
        from distributed.client import FutureCancelledError

        for fut in as_completed(list(futures), loop=self.client.loop):
            j = futures[fut]
            try:
                answer = fut.result()
            except FutureCancelledError:
                if lost:
                    raise ClusterError(lost[0]) from None
                if interrupt is not None and interrupt.is_set():
                    continue  # not run: the suite was stopped first
                raise ClusterError(f"lost the Dask scheduler at {self.address}") from None
            except Exception as exc:
                if self.client.status != "running":
                    raise ClusterError(f"lost the Dask scheduler at {self.address}") from None
                starts = self._starts(j)
                yield j, JobResult.could_not_run(j, error=f"{type(exc).__name__}: {exc} (started {len(starts)} time(s), "
                                                 f"on {', '.join(starts) or 'no worker'})", attempts=max(1, len(starts)),
                                                 worker=starts[-1] if starts else "")
                continue
            r = unpack(answer, out)
            r.scenario_path = str(j.scenario_path)  # the client's copy, not the worker's temporary one
            starts = self._starts(j)
            r.attempts = max(1, len(starts))
            if r.attempts > 1:
                r.problems = [*r.problems, f"ran {r.attempts} times: the worker(s) {', '.join(starts[:-1])} "
                              f"died while running it; {starts[-1]} ran it to the end"]
            fut.release()
            yield j, r

    def _starts(self, j: Job) -> list[str]:
        try:
            return self.attempts().get(j.id, [])
        except Exception:
            return []

    def close(self) -> None:
        try:
            self.client.close(timeout=5)
        except Exception:
            pass  # the scheduler may be gone already: nothing to close cleanly


def worker_argv(scheduler: str, arms: dict[str, list[str]], nthreads: int, name: str | None,
                extra: list[str]) -> list[str]:
    """distributed's own worker CLI arguments for ``hil worker``."""
    argv = [scheduler, "--nthreads", str(nthreads), "--nworkers", "1", "--no-nanny", "--no-dashboard"]
    if arms:
        argv += ["--resources", " ".join(f"{arm_resource(k)}={len(ips)}" for k, ips in sorted(arms.items()))]
    if name:
        argv += ["--name", name]
    return argv + extra


def run_worker(scheduler: str, arm_specs: list[str] | None, nthreads: int, name: str | None = None,
               extra: list[str] | None = None) -> int:
    """``hil worker``: distributed's ``dask worker`` in this process, with the arms as resources and $HIL_ARMS."""
    arms = parse_arms(arm_specs)
    if nthreads < 1:
        raise SuiteError(f"--nthreads {nthreads}: at least 1")
    check_reachable(scheduler)
    os.environ[ENV_ARMS] = arms_env(arms)
    from distributed.cli.dask_worker import main as dask_worker

    try:
        dask_worker.main(args=worker_argv(scheduler, arms, nthreads, name, extra or []), prog_name="hil worker",
                         standalone_mode=False)
    except KeyboardInterrupt:
        return 0
    return 0
