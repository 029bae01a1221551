"""Many sessions: in-process (sequentially, the model loaded once) or on a Ray cluster.

The session is the unit of work (its frames are tracked in order). On Ray, a pool of actors
each loads the model once, sets torch's thread count to its CPUs, reconstructs the sessions it
is given and writes each result file itself - so the session files and the output folder must
be on storage every node sees under the same path (docs/cluster.md) - and returns a small
summary. A session whose run fails (or whose actor dies) is retried once, on a fresh actor
when the actor died, with ``resume`` so the frames already written are kept. Both paths call
the same ``reconstruct_session``.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

from .config import ReconstructConfig
from .pipeline import ReconstructSummary, load_model, reconstruct_session

log = logging.getLogger(__name__)

RETRIES = 1


def run_local(sessions, out=None, config: ReconstructConfig | None = None, *,
              resume: bool = False, force: bool = False, model=None,
              on_start: Callable[[str], None] | None = None,
              progress: Callable[[str, int, int], None] | None = None,
              on_done: Callable[[ReconstructSummary], None] | None = None,
              cancel: Callable[[], bool] | None = None) -> list[ReconstructSummary]:
    """Reconstruct ``sessions`` one after the other in this process. The model is loaded once
    (FileNotFoundError / ValueError before any session when it cannot be)."""
    cfg = config or ReconstructConfig()
    model = model or load_model(cfg.model, cfg)
    out_list = []
    for s in sessions:
        s = str(s)
        if on_start:
            on_start(s)
        summ = reconstruct_session(
            s, out, cfg, resume=resume, force=force, model=model, cancel=cancel,
            progress=None if progress is None else (lambda d, n, s=s: progress(s, d, n)))
        if summ.status == "failed" and RETRIES:
            log.info("retrying %s after: %s", s, summ.reason)
            summ = reconstruct_session(s, out, cfg, resume=True, force=force, model=model,
                                       cancel=cancel)
        out_list.append(summ)
        if on_done:
            on_done(summ)
        if cancel is not None and cancel():
            break
    return out_list


# ---- Ray ---------------------------------------------------------------------------------------
def connect_ray(address: str | None = "auto", num_cpus: int | None = None) -> dict:
    """Use the Ray instance this process already started, else connect: ``"auto"`` (the
    cluster $RAY_ADDRESS or ``ray start`` on this machine names), an address
    (``HOST:6379``, ``ray://HOST:10001``), or ``"local"`` (start one here with ``num_cpus``).
    Returns ``ray.cluster_resources()``. ConnectionError (one line) when there is none."""
    import ray

    if not ray.is_initialized() and address not in (None, "local", "auto"):
        _check_reachable(address)
    if not ray.is_initialized():
        quiet = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR,
                     configure_logging=True)
        try:
            if address in (None, "local"):
                ray.init(num_cpus=num_cpus, **quiet)
            else:
                ray.init(address=address, **{k: v for k, v in quiet.items()
                                             if k != "include_dashboard"})
        except Exception as e:   # ConnectionError, RuntimeError, ValueError depending on cause
            from drivers.errors import first_line
            raise ConnectionError(f"cannot connect to a Ray cluster at {address!r}: "
                                  f"{first_line(e)}") from None
    return dict(ray.cluster_resources())


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Refuse an address nothing answers at within ``timeout_s`` (Ray itself retries for
    minutes before giving up)."""
    import socket
    from urllib.parse import urlsplit

    a = address if "://" in address else f"ray://{address}"
    u = urlsplit(a)
    try:
        host, port = u.hostname, u.port or (10001 if address.startswith("ray://") else 6379)
    except ValueError:
        raise ConnectionError(f"bad Ray address {address!r} (HOST:PORT or ray://HOST:PORT)") from None
    if not host:
        raise ConnectionError(f"bad Ray address {address!r} (HOST:PORT or ray://HOST:PORT)")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as e:
        raise ConnectionError(f"cannot connect to a Ray cluster at {address!r}: nothing answers "
                              f"at {host}:{port} ({e.strerror or e})") from None


def _worker_class():
    import ray

    @ray.remote
    class ReconstructWorker:
        """Loads the model once; reconstructs whole sessions."""

        def __init__(self, config: dict, cpus: int) -> None:
            import torch
            torch.set_num_threads(max(1, int(cpus)))
            self.cfg = ReconstructConfig.from_dict(config)
            self.model = load_model(self.cfg.model, self.cfg)

        def run(self, session: str, out, resume: bool, force: bool) -> dict:
            return reconstruct_session(session, out, self.cfg, resume=resume, force=force,
                                       model=self.model).to_dict()

    return ReconstructWorker


def run_ray(sessions, out=None, config: ReconstructConfig | None = None, *,
            resume: bool = False, force: bool = False, workers: int | None = None,
            cpus_per_worker: int = 1,
            on_start: Callable[[str], None] | None = None,
            on_done: Callable[[ReconstructSummary], None] | None = None
            ) -> list[ReconstructSummary]:
    """Reconstruct ``sessions`` on the connected Ray cluster (``connect_ray`` first) with
    ``workers`` actors of ``cpus_per_worker`` CPUs each (default: as many as the cluster's CPUs
    allow, at most one per session). Results come back in the order of ``sessions``."""
    import ray

    cfg = config or ReconstructConfig()
    paths = [str(Path(s).resolve()) for s in sessions]
    out_dir = None if out is None else str(Path(out).resolve())   # same path on every node
    if not paths:
        return []
    cpus = max(1, int(cpus_per_worker))
    if workers is None:
        workers = max(1, int(ray.cluster_resources().get("CPU", 1) // cpus))
    workers = max(1, min(int(workers), len(paths)))
    Worker = _worker_class().options(num_cpus=cpus, max_restarts=0)
    cdict = cfg.to_dict()
    actors = [Worker.remote(cdict, cpus) for _ in range(workers)]
    todo = list(range(len(paths)))
    tries = [0] * len(paths)
    results: dict[int, ReconstructSummary] = {}
    running: dict = {}            # future -> (session index, actor slot)

    def submit(slot: int) -> None:
        i = todo.pop(0)
        if on_start and tries[i] == 0:
            on_start(paths[i])
        again = tries[i] > 0
        running[actors[slot].run.remote(paths[i], out_dir, resume or again, force)] = (i, slot)

    for slot in range(workers):
        if todo:
            submit(slot)
    while running:
        ready, _ = ray.wait(list(running), num_returns=1)
        fut = ready[0]
        i, slot = running.pop(fut)
        try:
            summ = ReconstructSummary.from_dict(ray.get(fut))
        except Exception as e:       # the actor died or the task raised
            from drivers.errors import first_line
            summ = ReconstructSummary(paths[i], "", 0, "failed", f"worker failed: {first_line(e)}")
            if isinstance(e, ray.exceptions.RayActorError):
                actors[slot] = Worker.remote(cdict, cpus)
        tries[i] += 1
        if summ.status == "failed" and tries[i] <= RETRIES:
            log.info("retrying %s after: %s", paths[i], summ.reason)
            todo.insert(0, i)
        else:
            if summ.status == "failed" and tries[i] > 1:
                summ.reason = f"{summ.reason} (after {tries[i]} tries)"
            results[i] = summ
            if on_done:
                on_done(summ)
        if todo:
            submit(slot)
    for a in actors:
        try:
            ray.kill(a)
        except Exception:
            pass
    return [results[i] for i in range(len(paths))]
