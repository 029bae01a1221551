"""HOT-sim sequence generator: objects x grasps -> HOT-layout files, deterministic by seed.

Sequence i of a run gets category ``categories[i % n]``, object ``(i // n) % objects_per_category``
of that category (objects are identical across sequences: their rng depends only on the seed,
the category and the object index), and its own rng ``default_rng([seed, 2, i])`` for the grasp,
the camera and all noise. Output does not depend on the number of workers.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .objects import CATEGORIES, make_object, sample_surface
from .sensor import SENSORS, SensorConfig
from .writer import INCOMPLETE

PC_PLY_POINTS = 10000
MAX_RESOLUTION = 4096
"""Largest depth image side (``--resolution``); larger images do not fit in memory."""
MAX_SEQUENCES = 100_000
"""Most sequences of one run (``--sequences``; 300 x 40 frames take ~15 min on 2 cores)."""
MAX_VIEWS = 64
"""Most camera views per sequence (``--views``)."""
MAX_OCCUPANCY_POINTS = 2_000_000
"""Most occupancy samples per frame (``--occupancy-points``; HOT has 100000; each point costs
~70 bytes of working memory and 16 bytes on disk)."""


@dataclass
class SimConfig:
    """Options of a generation run (see ``capture simulate --help``)."""

    categories: tuple[str, ...] = CATEGORIES
    sequences: int = 6
    frames: int = 60
    seed: int = 0
    views: int = 1
    depth: bool = True
    width: int | None = None        # depth image size; None = the camera model's (oak 640x400)
    height: int | None = None
    occupancy_points: int = 100000
    objects_per_category: int = 5
    hand: str = "vitam-hand"
    protocol: str = "hot"           # phase layout (recon.sim.grasp.PROTOCOLS)
    sensor: SensorConfig | str = "realistic"   # tactile sensor model (recon.sim.sensor)
    camera: str = "oak"             # depth camera model (recon.sim.camera.CAMERAS_NAMES)
    grasp: str = "rich"             # grasp model (recon.sim.grasp.GRASPS)
    hand_shape: float = 0.0         # hand shape variation, x grasp.SHAPE_STD (0 = the mean hand)

    def __post_init__(self) -> None:
        from .grasp import GRASPS, PROTOCOLS

        if self.grasp not in GRASPS:
            raise ValueError(f"--grasp must be one of {', '.join(GRASPS)}, got {self.grasp!r}")

        if isinstance(self.sensor, str):
            self.sensor = SensorConfig(model=self.sensor)
        elif isinstance(self.sensor, dict):      # from a stored sim.json
            self.sensor = SensorConfig(**self.sensor)
        if not isinstance(self.sensor, SensorConfig):
            raise ValueError(f"sensor must be one of {', '.join(SENSORS)} or a SensorConfig")

        if self.protocol not in PROTOCOLS:
            raise ValueError(f"--protocol must be one of {', '.join(PROTOCOLS)}, got "
                             f"{self.protocol!r}")
        self.categories = tuple(self.categories)
        bad = [c for c in self.categories if c not in CATEGORIES]
        if bad or not self.categories:
            raise ValueError(f"unknown object categories {bad} (choose from {', '.join(CATEGORIES)})")
        if not 1 <= self.sequences <= MAX_SEQUENCES:
            raise ValueError(f"--sequences must be between 1 and {MAX_SEQUENCES}, got "
                             f"{self.sequences}")
        if not 2 <= self.frames <= 1000:
            raise ValueError("--frames must be between 2 and 1000 (HOT-like sequences use 50-100)")
        if not 1 <= self.views <= MAX_VIEWS:
            raise ValueError(f"--views must be between 1 and {MAX_VIEWS}, got {self.views}")
        if not 0 <= self.hand_shape <= 3:
            raise ValueError("--hand-shape must be between 0 and 3")
        if not 0 <= self.occupancy_points <= MAX_OCCUPANCY_POINTS:
            raise ValueError(f"--occupancy-points must be between 0 and {MAX_OCCUPANCY_POINTS}"
                             f" (HOT has 100000), got {self.occupancy_points}")
        from .camera import camera_preset

        preset = camera_preset(self.camera)          # validates the name
        if (self.width is None) != (self.height is None):
            raise ValueError("give both camera width and height, or neither")
        if self.width is None:
            self.width, self.height = preset.width, preset.height
        if not (16 <= self.width <= MAX_RESOLUTION and 16 <= self.height <= MAX_RESOLUTION):
            raise ValueError(f"camera resolution (--resolution) must be between 16x16 and "
                             f"{MAX_RESOLUTION}x{MAX_RESOLUTION}, got {self.width}x{self.height}")


@dataclass(frozen=True)
class Job:
    index: int
    category: str
    obj_index: int
    seq_number: int        # SequenceNNN (1-based) within its object


def jobs(cfg: SimConfig) -> list[Job]:
    n = len(cfg.categories)
    out, counts = [], {}
    for i in range(cfg.sequences):
        cat = cfg.categories[i % n]
        k = (i // n) % cfg.objects_per_category
        counts[(cat, k)] = counts.get((cat, k), 0) + 1
        out.append(Job(i, cat, k, counts[(cat, k)]))
    return out


def object_for(cfg: SimConfig, category: str, k: int):
    rng = np.random.default_rng([cfg.seed, 1, CATEGORIES.index(category), k])
    obj = make_object(category, rng, index=k)
    pc_ply = sample_surface(obj.vertices, obj.faces, PC_PLY_POINTS, rng)
    return obj, pc_ply


def split_of(cfg: SimConfig, job: Job) -> str:
    """train / val / test, 80 / 10 / 10 by a seeded hash; sequence 2 of an object is test and
    sequence 3 val, so small runs have every split."""
    if job.seq_number == 2:
        return "test"
    if job.seq_number == 3:
        return "val"
    u = np.random.default_rng([cfg.seed, 4, job.index]).random()
    return "train" if u < 0.8 else ("val" if u < 0.9 else "test")


_RIG = {}


def get_rig(name: str):
    """The hand model wrapped as a HandRig, cached per process."""
    if name not in _RIG:
        from recon.hand import load

        from .grasp import HandRig

        _RIG[name] = HandRig(load(name))
    return _RIG[name]


def run_job(job: Job, cfg: SimConfig, out: Path, rig=None) -> dict:
    """Simulate and write one sequence (all its views). Returns a summary dict."""
    from drivers.glove_layout import default_layout
    from recon.hand.hot_adapter import normalisation, world_params_to_hot

    from . import camera as cam_mod
    from .contact import MeshQuery
    from .simulate import raw_counts, simulate_sequence
    from .winding import occupancy_samples
    from .writer import frame_dir, write_hot_frame, write_sequence_meta

    t0 = time.perf_counter()
    rig = rig or get_rig(cfg.hand)
    betas = np.zeros(10)
    if cfg.hand_shape > 0:
        # this sequence's hand: its own rng stream, so the grasp draws do not move
        from .grasp import HandRig, draw_shape

        betas = draw_shape(np.random.default_rng([cfg.seed, 7, job.index]), cfg.hand_shape)
        rig = HandRig(rig.model, rig.anchors.shape[1], shape=betas)
    obj, pc_ply = object_for(cfg, job.category, job.obj_index)
    rng = np.random.default_rng([cfg.seed, 2, job.index])
    plan, frames = simulate_sequence(obj, rig, rng, cfg.frames, protocol=cfg.protocol,
                                     sensor=cfg.sensor, grasp=cfg.grasp)
    t_sim = time.perf_counter() - t0
    c, s = normalisation(pc_ply)
    lay = default_layout()
    ccfg = cam_mod.camera_preset(cfg.camera, cfg.width, cfg.height)
    palm_grasp = plan.approach_dir * 0.06
    cams = [cam_mod.random_camera(np.random.default_rng([cfg.seed, 3, job.index, v]),
                                  0.5 * palm_grasp, ccfg, avoid_dir=plan.approach_dir)
            for v in range(cfg.views)]
    seq_dir = frame_dir(out, obj.class_id, obj.name, job.seq_number, 1, 1).parent.parent
    from .contact import HOT_PRESSURE_REF_PA, SKIN_TOL_M
    from .simulate import FORCE_SCALE

    write_sequence_meta(seq_dir, {
        "format": "hot-sim", "version": "1.0", "seed": cfg.seed, "index": job.index,
        "config": asdict(cfg), "object": {"name": obj.name, "category": obj.category,
                                           "material": asdict(obj.material),
                                           "extent_m": obj.extent, "n_vertices": len(obj.vertices)},
        "plan": plan, "norm": {"c": c, "s": s},
        "cameras": [{"K": cm.intrinsics.matrix, "size": [cm.intrinsics.width, cm.intrinsics.height],
                     "T_cw": cm.T_cw} for cm in cams],
        "units": {"hot_pressure_ref_pa": HOT_PRESSURE_REF_PA, "force_scale": FORCE_SCALE,
                  "skin_tol_m": SKIN_TOL_M},
        "phases": [f.phase for f in frames],
        "hand_betas": betas,
    })
    t_io = t_depth = t_occ = 0.0
    max_pen = 0.0
    active = []
    for t, f in enumerate(frames):
        frng = np.random.default_rng([cfg.seed, 5, job.index, t])
        max_pen = max(max_pen, f.penetration)
        force = lay.scatter(f.force)
        active.append(int((f.force > 0).sum()))
        obj_n = (f.obj_vertices - c) / s
        ta = time.perf_counter()
        if cfg.occupancy_points:
            occ_p, occ = occupancy_samples(obj_n, obj.faces, cfg.occupancy_points, frng)
        else:
            occ_p, occ = np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
        t_occ += time.perf_counter() - ta
        # true contact labels: hand vertices inside or within 3 mm of the deformed surface
        qd = MeshQuery(f.obj_vertices, obj.faces)
        hv_depth = qd.depth(f.hand_vertices, outside=True)
        contact_hand = (hv_depth > -0.003).astype(np.float64)
        contact = np.zeros(len(occ_p))
        if contact_hand.any() and len(occ_p):
            from scipy.spatial import cKDTree

            dd, _ = cKDTree((f.hand_vertices[contact_hand > 0] - c) / s).query(
                occ_p, distance_upper_bound=0.003 / s)
            contact = np.isfinite(dd).astype(np.float64)
        rows = world_params_to_hot(f.pose, f.trans)
        # realistic: the sensor made the raw counts and read `force` back from them; ideal: raw
        # counts are made from `force` (the original order of random draws)
        raw = f.force_raw if f.force_raw is not None else raw_counts(force, frng)
        for v, cm in enumerate(cams):
            tb = time.perf_counter()
            if cfg.depth:
                pts, _ = cam_mod.render_points(cm, [(f.hand_vertices, rig.faces),
                                                    (f.obj_vertices, obj.faces)], frng)
            else:
                pts = np.zeros((0, 3))
            t_depth += time.perf_counter() - tb
            tb = time.perf_counter()
            write_hot_frame(
                frame_dir(out, obj.class_id, obj.name, job.seq_number, v + 1, t + 1),
                points_n=(pts - c) / s, force=force, pc_ply=pc_ply, occ_points=occ_p,
                occupancies=occ, obj_vertices_n=obj_n, faces=obj.faces,
                hand_vertices_n=(f.hand_vertices - c) / s, mano_rows=rows, contact=contact,
                extra_pc={"force_raw": raw, "force_gt": lay.scatter(f.force_gt),
                          "camera_K": cm.intrinsics.matrix,
                          "camera_size": np.array([cm.intrinsics.width, cm.intrinsics.height], np.int32),
                          "camera_T_cw": cm.T_cw, "norm": np.array([*c, s])},
                extra_pts={"contact_hand": contact_hand, "joints": (f.joints - c) / s,
                           "taxels": (f.taxels - c) / s,
                           "region_force": lay.region_means(force),
                           "pose": f.pose, "trans": f.trans, "betas": betas,
                           "obj_translation": f.obj_translation,
                           "penetration": np.float64(f.penetration)})
            t_io += time.perf_counter() - tb
    return {"index": job.index, "category": obj.category, "object": obj.name,
            "sequence": job.seq_number, "class_id": obj.class_id, "frames": len(frames),
            "views": len(cams), "split": split_of(cfg, job), "max_penetration_m": max_pen,
            "max_active_taxels": max(active), "seconds": time.perf_counter() - t0,
            "t_sim": t_sim, "t_occ": t_occ, "t_depth": t_depth, "t_io": t_io}


_WORKER = {}
PIN_WORKERS = __import__("os").environ.get("VITAM_SIM_PIN", "1") != "0"
"""Pin each worker process to its own core (see ``_init_worker``); VITAM_SIM_PIN=0 turns it
off (on a machine shared with other jobs a pinned worker cannot move off a busy core)."""

THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "TBB_NUM_THREADS")
"""Thread-pool sizes set to 1 in worker processes: each worker is one core's worth of work, and
torch, OpenBLAS and Open3D's (Embree/TBB, OpenMP) pools would otherwise each start a thread per
core in every worker and fight over the cores (2 workers were slower than 1 on 2 cores)."""


def _die_with_parent(parent: int | None) -> None:
    """Linux: this process gets SIGTERM when its parent dies (a killed ``capture simulate``
    must not leave workers writing into its output); exits at once when the parent is already
    gone. Elsewhere nothing."""
    import ctypes
    import os
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)       # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if parent is not None and os.getppid() != parent:
        os._exit(1)


def _init_worker(cfg: SimConfig, out: str, cores=None, parent: int | None = None) -> None:
    import os
    import signal

    # Ctrl-C reaches the whole process group: the parent stops the pool, a worker must not
    # raise KeyboardInterrupt into its job (or its start-up) and print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)

    if cores is not None:
        # one core per worker: Open3D's TBB pool sizes itself from the affinity mask, and
        # nothing else limits it
        try:
            core = cores.get(timeout=10)
            os.sched_setaffinity(0, {core})
        except Exception:  # noqa: BLE001 - no affinity support / queue trouble: run unpinned
            pass
    try:
        import torch

        torch.set_num_threads(1)
        torch.set_num_interop_threads(1)
    except (ImportError, RuntimeError):  # pragma: no cover - interop threads already started
        pass
    _WORKER["cfg"], _WORKER["out"] = cfg, Path(out)
    get_rig(cfg.hand)


def _work(job: Job) -> dict:
    return run_job(job, _WORKER["cfg"], _WORKER["out"])


def generate(out: str | Path, cfg: SimConfig, workers: int = 1, progress=None) -> list[dict]:
    """Generate ``cfg.sequences`` sequences under ``out`` (+ split files). ``progress(summary)``
    is called after each finished sequence. Returns the summaries in job order.

    ``out/SIMULATION_INCOMPLETE.txt`` (``INCOMPLETE``) marks the dataset until its split files are written:
    an interrupted or failed run leaves it, and readers (``recon.net.data``, ``recon.sim.stats``)
    refuse such a root. On an exception (KeyboardInterrupt included) the worker processes are
    stopped at once, queued sequences are not started, and the exception is raised."""
    from .writer import write_split_files

    out = Path(out)
    if out.is_dir() and any(out.iterdir()):
        # writing into an old run would mix two runs' frames and rewrite its split files
        raise FileExistsError(f"{out} is not empty: generate into a new or empty directory")
    out.mkdir(parents=True, exist_ok=True)
    marker = out / INCOMPLETE
    marker.write_text("capture simulate is writing this dataset, or was interrupted while "
                      "writing it: its sequences and split files are partial. Remove the "
                      "directory and simulate again.\n")
    todo = jobs(cfg)
    results: list[dict] = []
    if workers <= 1:
        for j in todo:
            r = run_job(j, cfg, out)
            results.append(r)
            if progress:
                progress(r)
    else:
        results = _generate_parallel(out, cfg, todo, min(workers, len(todo)), progress)
    results.sort(key=lambda r: r["index"])
    entries: dict[str, list[tuple[str, str]]] = {}
    for r in results:
        for v in range(r["views"]):
            entries.setdefault(r["class_id"], []).append(
                (r["split"], f"{r['object']}-Sequence{r['sequence']:03d}-Depth{v + 1:03d}"))
    write_split_files(out, entries)
    marker.unlink()
    return results


def usable_cores() -> list[int]:
    """The CPU cores this process may run on (its affinity mask), sorted; [] where the OS does
    not say (not Linux)."""
    import os

    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return []


def _generate_parallel(out: Path, cfg: SimConfig, todo: list[Job], workers: int,
                       progress) -> list[dict]:
    """``todo`` on ``workers`` spawned processes (see ``generate``)."""
    import multiprocessing as mp
    import os
    import signal
    import threading
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    cores = None
    avail = usable_cores()
    if PIN_WORKERS and 1 < workers <= len(avail):
        cores = ctx.Queue()
        for k in range(workers):
            cores.put(avail[k % len(avail)])
    results: list[dict] = []
    # spawned workers inherit the environment (single-threaded pools from the start) and an
    # ignored SIGINT (a Ctrl-C during their start-up must not print tracebacks; see
    # _init_worker); both are the parent's own again once the workers are started
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: "1" for k in THREAD_ENV})
    main = threading.current_thread() is threading.main_thread()   # signal needs the main one
    old_int = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None

    def restore() -> None:
        nonlocal saved, old_int
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        saved = {}
        if old_int is not None:
            signal.signal(signal.SIGINT, old_int)
            old_int = None

    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(cfg, str(out), cores, os.getpid()))
    futs = []
    try:
        futs = [ex.submit(_work, j) for j in todo]     # starts the workers
        restore()
        for fu in as_completed(futs):
            r = fu.result()
            results.append(r)
            if progress:
                progress(r)
    except BaseException:
        # stop now: nothing queued starts, the running sequences are abandoned (the
        # INCOMPLETE marker stays); shutdown alone would finish every queued sequence first
        for fu in futs:
            fu.cancel()
        for proc in list((getattr(ex, "_processes", None) or {}).values()):
            proc.terminate()
        ex.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        restore()
    ex.shutdown(wait=True)
    return results


def holds_dataset(root: str | Path) -> bool:
    """Whether ``root`` holds a simulated dataset (a ``CLASS/OBJECT/SequenceNNN/sim.json``),
    complete or not."""
    return any(Path(root).glob("*/*/Sequence*/sim.json")) or (Path(root) / INCOMPLETE).exists()



def session_names(cfg: SimConfig) -> list[str]:
    """The session file names ``write_sessions`` gives the sequences of a run of ``cfg``
    (``<object>-SequenceNNN-DepthNNN.h5``; objects are named ``<category><k:02d>``)."""
    return [f"{j.category}{j.obj_index:02d}-Sequence{j.seq_number:03d}-Depth{v + 1:03d}.h5"
            for j in jobs(cfg) for v in range(cfg.views)]


def write_sessions(root: str | Path, sessions_dir: str | Path, fps: float = 30.0,
                   progress=None) -> list[Path]:
    """Import every generated sequence (DepthNNN) under ``root`` into a session file
    ``sessions_dir/<object>-SequenceNNN-DepthNNN.h5`` through sessions.hot_io (ground truth and
    the extra keys are kept under /hot/...). Returns the session paths."""
    from sessions.hot_io import default_name, find_all, import_hot

    out = []
    for seq in find_all(root):
        p = Path(sessions_dir) / f"{default_name(seq)}.h5"
        out.append(import_hot(seq, p, fps=fps))
        if progress:
            progress(p)
    return out
