"""capture export: session -> HOT layout or Open3D RGBD dataset; reconstruction -> meshes,
glTF, hand parameters or HOT-layout predictions."""
from __future__ import annotations

import argparse
from pathlib import Path

from capture.args import number
from drivers.errors import first_line
from drivers.fileio import HDF5_FILE, file_format

NAME = "export"
HELP = ("export a session (--hot DIR, --open3d DIR) or a reconstruction S.recon.h5 (--meshes DIR, "
        "--gltf FILE, --params FILE, --hot DIR)")
DESCRIPTION = """A session S.h5:
--hot DIR: write the session as a HOT-style sequence under DIR
(<class>/<object>/SequenceNNN/DepthNNN/FrameNNN/{pointcloud,points}.npz and split lists). Imported
sequences come back bit-exact; live recordings are written per synchronised pair (points from the
depth image in camera-frame metres, force from the calibration).
--open3d DIR: depth sessions as depth/NNNNNN.png (16-bit mm), color/ (grey placeholders),
camera_intrinsic.json and config.json for Open3D's reconstruction system.

A reconstruction S.recon.h5 (capture reconstruct; metres in the result's frame):
--meshes DIR: hand_NNNNNN.ply and object_NNNNNN.ply per frame (--mesh-format obj for OBJ); DIR
must not already hold exported meshes.
--gltf FILE.glb: one animated binary glTF scene, frames shown at the session's times.
--params FILE: hand pose, translation, shape and joints per frame (.npz or .json) with units,
frame, handedness and the MANO convention stated.
--hot DIR: the predictions in the HOT layout (mano, points_obj + faces, pc_hand; n.u.) beside
the session's clouds and forces (the session must be where the result says, or --session).
--net exports the network's hand instead of the refined one."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session file (.h5) or reconstruction (.recon.h5)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--hot", metavar="DIR", help="HOT dataset root to write into")
    g.add_argument("--open3d", metavar="DIR", help="Open3D RGBD dataset directory to create")
    g.add_argument("--meshes", metavar="DIR", help="reconstruction: per-frame hand and object meshes")
    g.add_argument("--gltf", metavar="FILE", help="reconstruction: one animated glTF scene (.glb)")
    g.add_argument("--params", metavar="FILE", help="reconstruction: hand parameters (.npz or .json)")
    p.add_argument("--max-skew-ms", type=number(min=0, min_open=True, unit="ms"), default=50.0,
                   help="pairing tolerance for live recordings (default 50 ms)")
    p.add_argument("--mesh-format", choices=("ply", "obj"), default="ply", help="--meshes file format")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--net", action="store_true", help="reconstruction: the network's hand, not the refined one")
    p.add_argument("--session", dest="source_session", metavar="S.h5",
                   help="reconstruction --hot: the source session (default: the path the result stores)")


def _reconstruction_problem(path) -> str | None:
    """None when ``path`` opens as a reconstruction, else why not (one line)."""
    from sessions.reconstruction import open_reconstruction
    try:
        open_reconstruction(path).close()
    except Exception as e:
        return first_line(e) or type(e).__name__
    return None


def _readable_hdf5(path) -> bool:
    """True when ``path`` opens as a plain HDF5 file: a file that is then not a reconstruction
    is another kind of file, not a damaged one (SWMR is not tried: it opens truncated files)."""
    import h5py

    try:
        with h5py.File(path, "r"):
            return True
    except Exception:
        return False


def _write_error(e: OSError, target) -> str:
    """One line for an OSError met while writing ``target``: the OS's reason and the path it
    names (never a temporary file's name, never an errno prefix); an error raised with a
    message of its own keeps it."""
    if e.errno is None or not e.strerror:
        return first_line(e)
    where = str(e.filename or "")
    if not where or Path(where).name.endswith(".tmp") or Path(where) == Path(str(target)):
        return f"cannot write {target}: {e.strerror}"
    return f"cannot write {target}: {e.strerror} ({where})"


def run(args) -> int:
    from capture.cli import CommandError

    why = _reconstruction_problem(args.session)
    if why is None:
        return _run_reconstruction(args)
    if args.meshes or args.gltf or args.params:
        from sessions.reconstruction import SUFFIX
        p = Path(args.session)
        # named as a result, missing, or an HDF5 file that does not open (truncated): say what
        # is wrong with it; any other file is simply not a reconstruction
        if str(args.session).endswith(SUFFIX) or not p.is_file() or \
                (file_format(p) == HDF5_FILE and not _readable_hdf5(p)):
            raise CommandError(why)
        raise CommandError(f"{args.session} is not a reconstruction (S.recon.h5): --meshes, --gltf "
                           f"and --params export results of 'capture reconstruct'")
    from tqdm import tqdm

    from sessions.format import SessionFormatError
    from sessions.hot_io import export_hot, export_open3d
    from sessions.reader import Session

    try:
        with Session(args.session) as s:
            n = len(s.camera) if s.camera is not None else 0
            state = s.state
    except SessionFormatError as e:
        raise CommandError(first_line(e)) from None
    if state == "recording":
        raise CommandError(f"{args.session} is not finalised (live or interrupted); "
                           f"run 'capture validate --repair' first")
    try:
        with tqdm(total=n, unit="frame", desc="export",
                  disable=True if args.quiet else None) as bar:
            if args.hot:
                out = export_hot(args.session, args.hot, max_skew_ms=args.max_skew_ms,
                                 progress=bar.update)
            else:
                out = export_open3d(args.session, args.open3d, progress=bar.update)
    except SessionFormatError as e:
        raise CommandError(first_line(e)) from None
    print(f"wrote {out}")
    return 0


def _run_reconstruction(args) -> int:
    from tqdm import tqdm

    from capture.cli import CommandError
    from recon.reconstruct import export as X
    from sessions.reconstruction import open_reconstruction

    if args.open3d:
        raise CommandError("--open3d exports sessions, not reconstructions")
    from drivers.fileio import replace_refusal
    target = args.gltf or args.params
    why = target and replace_refusal(target, inputs=(args.session, args.source_session))
    if why:
        raise CommandError(why)
    refined = not args.net
    target = args.meshes or args.gltf or args.params or args.hot
    try:
        with open_reconstruction(args.session) as r:
            if r.frames == 0:
                raise CommandError(f"{args.session} has no reconstructed frames")
            partial = r.status != "complete"
            n, planned = r.frames, r.planned_frames
            with tqdm(total=r.frames, unit="frame", desc="export",
                      disable=True if args.quiet else None) as bar:
                if args.meshes:
                    files = X.export_meshes(r, args.meshes, args.mesh_format, refined,
                                            progress=bar.update)
                    empty = n - sum(q.name.startswith("object_") for q in files)
                    out = f"{len(files)} meshes in {args.meshes}" + (
                        f" ({empty} of {n} frames have an empty object mesh: no object file)"
                        if empty else "")
                elif args.gltf:
                    out = X.export_gltf(r, args.gltf, refined, progress=bar.update)
                elif args.params:
                    out = X.export_params(r, args.params)
                else:
                    from sessions.reader import Session
                    src = args.source_session or r.source.get("path")
                    if not src:
                        raise CommandError(f"{args.session} names no source session; give --session")
                    if not args.source_session and not Path(src).is_file():
                        raise CommandError(f"the result's source session {src} is not there (moved?); "
                                           f"give it with --session PATH")
                    with Session(src) as s:
                        out = X.export_hot(r, s, args.hot, refined, progress=bar.update)
    except ValueError as e:          # SessionFormatError included
        raise CommandError(first_line(e)) from None
    except OSError as e:             # FileExistsError included
        raise CommandError(_write_error(e, target)) from None
    if partial:
        print(f"note: {args.session} is partial ({n} of {planned} planned frames: still being "
              f"written, or run 'capture reconstruct --resume'); exported its {n} frames")
    print(f"wrote {out}")
    return 0
