"""The force calibration as one procedure: a load plan (a rest step, then each load on each
region), the frames recorded at each step, and the fitted curves (``calib.force_fit``).

A front end supplies ``ask(text)``: it shows the operator the step's instruction and returns when
the load is in place (raising to abort; nothing is written then). With the calibration bench
(``--glove emulated``) the bench applies each load itself after the answer.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Callable, Literal

from drivers.glove_convert import GloveCalibration
from drivers.glove_layout import GloveLayout, default_layout

from .devices import DEFAULT_BAUD, collect_frames, open_glove
from .drift import DriftConfig, enable_drift
from .force_fit import (FitConfig, FitError, ForceCalibrationResult, LoadStep, fit_calibration,
                        load_steps_file, save_steps_file)
from .jobs import check_positive, check_writable, resolve_base


@dataclass(frozen=True)
class PlanStep:
    """One step of the load plan: ``load`` (N; 0 = rest) on ``region`` (None at rest)."""

    region: str | None
    load: float
    instruction: str


@dataclass
class ForceJob:
    """What a force calibration records (or reads), fits and writes.

    glove + loads: record live; the plan is a rest step, then every load (N, in order) on every
      region (default all 22, one after another), ``seconds`` of frames per step after
      ``settle_s`` s. from_files: fit load recordings (.npz, from ``save_recording``) instead;
      then ``regions`` holds at most the one region the loads were placed on.
    mode: one curve per block of the base table, or one per taxel. skip_failed: a refused fit
      keeps the base parameters instead of refusing the calibration.
    """

    glove: str | None = None
    loads: tuple[float, ...] = ()
    regions: tuple[str, ...] = ()
    from_files: tuple[str, ...] = ()
    mode: Literal["block", "taxel"] = "block"
    seconds: float = 2.0
    settle_s: float = 0.3
    baud: int = DEFAULT_BAUD
    base: GloveCalibration | str | os.PathLike | None = None
    out: str | None = None
    save_recording: str | None = None
    skip_failed: bool = False
    drift: bool = False
    drift_config: DriftConfig | None = None
    fit: FitConfig = field(default_factory=FitConfig)

    def __post_init__(self) -> None:
        layout = default_layout()
        self.loads = tuple(float(x) for x in self.loads)
        self.regions = tuple(self.regions)
        self.from_files = tuple(os.fspath(p) for p in self.from_files)
        bad = [r for r in self.regions if r not in layout.region_names]
        if bad:
            raise FitError(f"unknown region {bad[0]!r}; regions: {', '.join(layout.region_names)}")
        if self.mode not in ("block", "taxel"):
            raise FitError(f"--mode must be block or taxel, not {self.mode!r}")
        if self.from_files:
            if len(self.regions) > 1:
                raise FitError("--from-files takes at most one --region (the files name theirs)")
            if self.glove or self.loads:
                raise FitError("--from-files replaces --glove/--loads; give one or the other")
        else:
            if not self.glove:
                raise FitError("give --glove PORT (or --from-files REC.npz)")
            if not self.loads:
                raise FitError("give the loads to apply: --loads 0.1,0.5,2,8,25")
            if any(not (x > 0) or x == float("inf") for x in self.loads):
                raise FitError("--loads must all be finite and > 0 (the rest step is added first)")
            self.seconds = check_positive(self.seconds, "--seconds")
            self.settle_s = check_positive(self.settle_s, "--settle", strict=False)
        for path in (self.out, self.save_recording):
            if path is not None:
                check_writable(path, inputs=self.from_files)
        if not self.from_files and len(set(self.loads)) < self.fit.min_levels:
            # before any step is recorded, not after the operator went through them all
            raise FitError(f"--loads: the force fit needs at least {self.fit.min_levels} "
                           f"distinct loads, got {len(set(self.loads))}")
        self.base = resolve_base(self.base)

    @property
    def source(self) -> str:
        """The command that reproduces this calibration (the calibration's ``source``)."""
        if self.from_files:
            return "capture calibrate force --from-files " + " ".join(self.from_files)
        return (f"capture calibrate force --glove {self.glove} --loads "
                + ",".join(f"{x:g}" for x in self.loads))

    def plan(self, layout: GloveLayout | None = None) -> list[PlanStep]:
        """The live load plan: the rest step, then each load on each region."""
        regions = self.regions or tuple((layout or default_layout()).region_names)
        return ([PlanStep(None, 0.0, "remove every load from the glove and keep it still")]
                + [PlanStep(reg, L, f"place {L:g} N on {reg}") for reg in regions
                   for L in self.loads])


def record_plan(job: ForceJob, ask: Callable[[str], None],
                notify: Callable[[str], None] = lambda line: None, glove=None,
                layout: GloveLayout | None = None) -> list[LoadStep]:
    """Walk the load plan on a glove (``glove`` started, left open; else one opened for
    ``job.glove`` and closed): ``ask`` the operator at each step, record, report with ``notify``."""
    own = glove is None
    dev = open_glove(job.glove, job.baud) if own else glove
    bench = getattr(dev, "emulator", None) if job.glove == "emulated" else None
    steps: list[LoadStep] = []
    try:
        plan = job.plan(layout)
        for i, step in enumerate(plan):
            ask(f"[{i + 1}/{len(plan)}] {step.instruction}")
            if bench is not None:
                bench.set_load(step.region, step.load)
            time.sleep(job.settle_s)
            frames = collect_frames(dev, job.seconds)
            steps.append(LoadStep(step.load, frames, step.region or ""))
            notify(f"  recorded {len(frames)} frames at {step.load:g} N")
        if bench is not None:
            bench.set_load(None, 0.0)
    finally:
        if own:
            dev.close()
    return steps


def run_force(job: ForceJob, ask: Callable[[str], None] | None = None,
              notify: Callable[[str], None] = lambda line: None, glove=None,
              layout: GloveLayout | None = None) -> ForceCalibrationResult:
    """Record the load plan (or read ``job.from_files``), fit, and write ``job.out``.
    ``ask`` is required for a live plan (see ``record_plan``)."""
    layout = layout or default_layout()
    if job.from_files:
        steps = [s for path in job.from_files for s in load_steps_file(path)]
    else:
        if ask is None:
            raise FitError("a live force calibration needs an operator (ask)")
        steps = record_plan(job, ask, notify, glove, layout)
        if job.save_recording:
            save_steps_file(job.save_recording, steps)
            notify(f"kept the recording in {job.save_recording}")
    res = fit_calibration(steps, job.base, region=job.regions[0] if len(job.regions) == 1 else None,
                          mode=job.mode, layout=layout, config=job.fit,
                          skip_failed=job.skip_failed)
    res.calibration.source = job.source
    if job.drift:
        enable_drift(res.calibration, job.drift_config)
    if job.out:
        res.calibration.save(job.out)
    return res

