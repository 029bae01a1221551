"""capture gui: the desktop app (PySide6 + pyqtgraph); Qt is imported only inside run()."""
from __future__ import annotations

import argparse

from capture.args import number

NAME = "gui"
HELP = "desktop app: live tactile and 3-D views, recording, playback, calibration"
DESCRIPTION = """\
Desktop app for recording sessions: devices panel (glove port / virtual glove, camera),
live tactile heatmap and hand regions, 3-D point cloud, recording with markers (space bar
records/stops), session browser with playback, and calibration (tare, mask, time offset).

examples:
  capture gui                                   start with no devices
  capture gui --demo                            virtual glove + synthetic depth camera
  capture gui --glove emulated --camera replay:recordings/S.h5
  capture gui --demo --screenshot gui.png --after 3   save the window and exit
  capture gui --tab reconstruction --model net.safetensors   reconstructions of recorded sessions
  capture gui --demo --tab reconstruction --screenshot recon.png --after 2
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--demo", action="store_true",
                   help="start the virtual glove and the synthetic depth camera at once")
    p.add_argument("--screenshot", metavar="OUT.png",
                   help="render the window after --after seconds, save it as PNG and exit "
                        "(works without a display: Qt's offscreen platform)")
    p.add_argument("--after", type=number(min=0, max=3600, unit="s"), default=2.0, metavar="S",
                   help="seconds of live data before the screenshot (default 2)")
    p.add_argument("--tab", choices=("views", "sessions", "reconstruction", "calibration"),
                   default="views",
                   help="tab to show at start (default views); with --demo the reconstruction "
                        "tab reconstructs a short simulated grasp, and --after counts from its "
                        "first reconstructed frame")
    p.add_argument("--open", metavar="SESSION", dest="open_path",
                   help="show this session's reconstruction (S.h5 or S.recon.h5) in the "
                        "reconstruction tab at start (implies --tab reconstruction)")
    p.add_argument("--model", metavar="CKPT",
                   help="tracking-net checkpoint (.safetensors) for reconstructions started in "
                        "the app (default: the shipped one)")
    p.add_argument("--sessions", metavar="DIR",
                   help="session folder for recording and the browser (default ./recordings)")
    from drivers.sources import SOURCES

    p.add_argument("--glove", metavar="SPEC",
                   help=f"connect this glove at start: {SOURCES.help('glove', exclude=('none',))}")
    p.add_argument("--camera", metavar="SPEC",
                   help=f"connect this camera at start: {SOURCES.help('camera')}")
    p.add_argument("--fps", type=number(min=10, max=60, unit="Hz"), default=30.0, metavar="HZ",
                   help="view refresh rate in Hz, 10-60 (default 30; the camera's own rate is "
                        "--oak-fps)")
    from drivers.oak import add_oak_arguments

    add_oak_arguments(p)     # the initial OAK settings; the devices panel changes them live


def run(args) -> int:
    from capture.cli import CommandError
    from drivers.errors import first_line
    from drivers.oak import OakConfig, oak_config_overrides, oak_settings_for

    if args.screenshot and not args.screenshot.lower().endswith(".png"):
        raise CommandError("--screenshot must name a .png file")
    overrides = oak_config_overrides(args)
    if args.camera:
        oak_settings_for(args.camera, overrides)
    OakConfig(**overrides)                     # bad combinations: one line, before Qt starts
    from sessions.sources import SOURCES

    for role, spec in (("glove", args.glove), ("camera", args.camera)):
        if spec:
            try:                               # a misspelt spec: one line, before Qt starts (a
                SOURCES.config(spec, role)     # device that is absent is the app's to report)
            except ValueError as e:
                raise CommandError(f"--{role}: {first_line(e)}", 2) from None
    from pathlib import Path

    if args.sessions and Path(args.sessions).exists() and not Path(args.sessions).is_dir():
        raise CommandError(f"--sessions {args.sessions}: a file, not a folder of sessions", 2)

    if args.model and not Path(args.model).is_file():
        raise CommandError(f"--model {args.model}: no such checkpoint file")
    if args.open_path:
        if not Path(args.open_path).is_file():
            raise CommandError(f"--open {args.open_path}: no such file")
        if args.tab == "views":
            args.tab = "reconstruction"
    from PySide6 import QtCore

    # One OpenGL share group for every 3-D view (see capture.gui.recon_scene.make_shared_gl_view);
    # it must be set before the application object exists.
    QtCore.QCoreApplication.setAttribute(QtCore.Qt.ApplicationAttribute.AA_ShareOpenGLContexts)
    from capture.gui.app import NoDisplayError, run_app

    try:
        if args.tab != "views" or args.model or args.open_path:
            from capture.gui.recon_demo import run_app_on_tab

            return run_app_on_tab(tab=args.tab, demo=args.demo, screenshot=args.screenshot,
                                  after=args.after, sessions_dir=args.sessions, glove=args.glove,
                                  camera=args.camera, refresh_hz=args.fps,
                                  oak_settings=overrides, model=args.model,
                                  open_path=args.open_path)
        return run_app(demo=args.demo, screenshot=args.screenshot, after=args.after,
                       sessions_dir=args.sessions, glove=args.glove, camera=args.camera,
                       refresh_hz=args.fps, oak_settings=overrides)
    except NoDisplayError as e:
        raise CommandError(str(e)) from None
