"""`capture gui --tab reconstruction` (and ``--model``): the app opened on a given tab, and the
Reconstruction tab's demo.

With ``--demo`` the Reconstruction tab gets something to show without any files: a short
simulated grasp (``recon.sim``, ground truth included, in a temporary folder removed at exit)
imported as a session and reconstructed in the background worker, as the *Reconstruct* button
would, with the checkpoint given by ``--model``, else the shipped one. While no trained
checkpoint is shipped, the demo falls back to a randomly initialised tiny network and says so
on screen: the shapes it draws are then not a reconstruction, only the app's plumbing.

``--screenshot`` on the Reconstruction tab counts ``--after`` from the moment the view shows
its first reconstructed frame (the live tabs count from the devices' first frames).
"""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

TABS = ("views", "sessions", "reconstruction", "calibration")
DEMO_FRAMES = 12
RECON_WAIT_S = 300.0   # longest wait for the demo's first reconstructed frame before a screenshot
UNTRAINED_NOTE = ("DEMO with an untrained network (random weights; no trained checkpoint is "
                  "shipped yet, give one with --model): the shapes are not a reconstruction")


def make_demo_session(folder: Path, frames: int = DEMO_FRAMES, seed: int = 7) -> Path:
    """A short simulated bottle grasp (ground truth included) as a session file in ``folder``."""
    from recon.sim.generate import SimConfig, generate, write_sessions

    data = folder / "sim"
    generate(data, SimConfig(categories=("bottle",), sequences=1, frames=frames, seed=seed,
                             width=160, height=100, occupancy_points=0, protocol="full"),
             workers=1)
    return Path(write_sessions(data, folder / "sessions")[0])


def demo_model(folder: Path, model: str | None) -> tuple[str, bool]:
    """(checkpoint path, trained?): ``model``, else the shipped checkpoint, else a random-init
    tiny net written to ``folder`` (trained = False)."""
    from recon.net.tracker import SHIPPED

    if model:
        return str(model), True
    if SHIPPED.is_file():
        return str(SHIPPED), True
    import torch

    from recon.net.checkpoint import save_checkpoint
    from recon.net.config import NetConfig
    from recon.net.model import TrackingNet

    torch.manual_seed(0)
    net = TrackingNet(NetConfig.tiny()).eval()
    path = folder / "untrained-tiny.safetensors"
    save_checkpoint(path, net, meta={"note": "random init: capture gui --demo without a trained model"})
    return str(path), False


def demo_main(folder: str, model: str | None, queue, stop_event, app_nice: int | None = None) -> None:
    """Child process: the demo session and model (simulation is CPU-bound; in the app's process
    it would hold the GIL against the views). Sends ("demo", {session, model, trained}) or
    ("error", {message}), then ("finished", {})."""
    try:
        session = make_demo_session(Path(folder))
        ckpt, trained = demo_model(Path(folder), model)
        queue.put(("demo", {"session": str(session), "model": ckpt, "trained": trained}))
    except Exception as e:
        from drivers.errors import first_line

        queue.put(("error", {"message": first_line(e)}))
    queue.put(("finished", {}))


def start_recon_demo(win, model: str | None, on_error=None):
    """Make the demo session (in a child process) and reconstruct it in the worker."""
    from .recon_worker import ProcessJob, when_server_ready

    tmp = Path(tempfile.mkdtemp(prefix="vitam-gui-demo-"))
    win.destroyed.connect(lambda *_: shutil.rmtree(tmp, ignore_errors=True))
    win.recon.title.setText("demo: simulating a grasp and importing it as a session\u2026")

    def message(kind: str, p: dict) -> None:
        if kind == "demo":
            win.recon.model_path = p["model"]
            win.recon.note = "" if p["trained"] else UNTRAINED_NOTE
            win.recon.run_batch([p["session"]])
        elif kind == "error":
            failed(p["message"])

    def failed(msg: str) -> None:
        win.show_error("Reconstruction demo", f"Could not make the demo session: {msg}")
        if on_error is not None:
            on_error(msg)

    job = ProcessJob(demo_main, (str(tmp), model), name="demo", parent=win)
    job.message.connect(message)
    job.crashed.connect(failed)

    def start() -> None:
        import shiboken6

        if shiboken6.isValid(win) and win.isVisible():   # not once the window has closed
            job.start_when_ready()       # the server is ready: starts now (a failure: crashed)

    # started once the fork server has preloaded (in the background), not on the GUI thread
    when_server_ready(start)
    return job


def run_app_on_tab(tab: str = "views", demo: bool = False, screenshot: str | None = None,
                   after: float = 2.0, sessions_dir: str | None = None, glove: str | None = None,
                   camera: str | None = None, refresh_hz: float = 30.0, size=(1480, 900),
                   oak_settings: dict | None = None, model: str | None = None,
                   open_path: str | None = None) -> int:
    """``capture.gui.app.run_app`` plus the tab to show, the Reconstruction tab's model (and
    demo) and ``open_path``: a session (or its ``.recon.h5``) whose reconstruction the
    Reconstruction tab shows at start. Returns the exit code."""
    import os

    from .app import (SCREENSHOT_WAIT_S, device_errors, devices_connected, devices_ready,
                      dispose_window, make_app, needs_offscreen, open_window, schedule_screenshot,
                      wanted_devices)

    if tab not in TABS:
        raise ValueError(f"--tab must be one of {', '.join(TABS)}")
    if needs_offscreen(bool(screenshot)):
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
    app = make_app()

    def settings(win) -> None:
        if model:
            win.recon.model_path = str(model)
        pages = {"views": win.tabs.widget(0), "sessions": win.browser,
                 "reconstruction": win.recon, "calibration": win.calib_tab}
        win.tabs.setCurrentWidget(pages[tab])

    win = open_window(demo=demo, sessions_dir=sessions_dir, glove=glove, camera=camera,
                      refresh_hz=refresh_hz, size=size, oak_settings=oak_settings,
                      before_show=settings)
    result = {"code": 0}
    recon_demo = demo and tab == "reconstruction"
    failed = {"msg": None}
    if recon_demo:
        start_recon_demo(win, model, on_error=lambda m: failed.update(msg=m))
    wait_recon = recon_demo or bool(open_path)
    if open_path:
        win.recon.error.connect(lambda title, text: failed.update(msg=text.splitlines()[-1]))
        win.open_reconstruction(open_path)
    if screenshot:
        wanted = wanted_devices(demo, glove, camera)
        errors = device_errors(win)

        def ready() -> bool:
            if not wait_recon:
                return devices_ready(win, wanted)
            if failed["msg"] is not None:
                return True
            d = win.recon.data
            return d is not None and d.frames > 0 and win.recon.view_after.frames_drawn > 0

        def describe() -> str:
            if tab != "reconstruction":
                return ""
            d = win.recon.data
            return (f", reconstruction: {d.frames} frame(s) of {d.session_path.name}"
                    if d is not None else ", reconstruction: none shown")

        def check() -> bool:
            if wait_recon and (failed["msg"] is not None or win.recon.data is None):
                print("capture gui: error: the Reconstruction tab showed no frame"
                      + (f" ({failed['msg']})" if failed["msg"] else ""), file=sys.stderr)
                return False
            return devices_connected(win, wanted, errors)

        result = schedule_screenshot(app, win, Path(screenshot), after, ready=ready,
                                     wait_s=RECON_WAIT_S if wait_recon else SCREENSHOT_WAIT_S,
                                     describe=describe, check=check)
    code = app.exec()
    dispose_window(app, win)
    return result["code"] or int(code or 0)
