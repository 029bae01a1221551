"""One grasp sequence, frame by frame: hand solve, contact, deformation, tactile, GT.

Everything here is in the object frame (metres) until ``FrameGT``: its world-frame arrays add the
rigid lift of hand and object (world = object frame + (0, 0, lift)). The force model:
taxel pressure p (Pa, Hertz, contact.taxel_pressures, at the skin patch each taxel really sits
on) -> HOT normalised pressure p / 17 MPa (``force_gt``) -> the tactile sensor model
(``sensor.SensorConfig``):

- ``realistic`` (default): misregistered glove, fabric thickness, gain, hysteresis, lag,
  row/column crosstalk, drift, noise floor, saturation, dead/stuck taxels, then calibration
  force units = HOT units x ``FORCE_SCALE`` -> inverse block calibration -> raw ADC counts with
  ADC noise (``force_raw``) -> back through the calibration -> ``force`` (recon.sim.sensor).
- ``ideal``: 5 % multiplicative noise, 2e-4 detection threshold -> ``force``; ``force_raw`` is
  made from it afterwards (``raw_counts``, +-1.5 count ADC noise). The original model, kept bit
  for bit for tests.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.hot import FORCE_UNITS_PER_HOT

from . import contact as C
from .deform import ObjectState, contact_modulus, hertz_depth, object_share
from .grasp import FINGERS, GRASPS, GraspPlan, HandRig, _ease, axis_angle_to_matrix, \
    enrich_plan, grasp_rotation, make_plan, matrix_to_axis_angle
from .objects import SimObject
from .sensor import SensorConfig

FORCE_SCALE = FORCE_UNITS_PER_HOT
"""Calibration force units per HOT normalised-pressure unit (``drivers.hot.FORCE_UNITS_PER_HOT``):
HOT 0.015 -> 15 units, just below the weakest block's saturation (f_max 18) of the default
calibration, several hundred ADC counts above the zero-load reading for typical taxels (replay
error < 10 %)."""
FORCE_THRESHOLD = 2e-4
FORCE_NOISE = 0.05
ADC_NOISE = 1.5


@dataclass
class FrameGT:
    """Ground truth of one frame, world frame, metres."""

    pose: np.ndarray            # (48,) axis-angle, flat-hand-mean relative
    trans: np.ndarray           # (3,) m
    hand_vertices: np.ndarray   # (V, 3)
    joints: np.ndarray          # (21, 3)
    taxels: np.ndarray          # (456, 3)
    obj_vertices: np.ndarray    # (Vo, 3) deformed object mesh
    obj_translation: np.ndarray  # (3,) rigid lift
    pressure: np.ndarray        # (456,) Pa, noise-free
    force_gt: np.ndarray        # (456,) HOT units, noise-free
    force: np.ndarray           # (456,) HOT units, with the sensor model
    penetration: float          # max GT hand-vertex depth inside the object (m)
    phase: str
    force_raw: np.ndarray | None = None   # (24, 48) uint16 ADC counts (realistic sensor only)


class HandSolver:
    """Per-frame placement of the wrist and finger flexions against the object's reference."""

    def __init__(self, rig: HandRig, plan: GraspPlan, state: ObjectState) -> None:
        self.rig, self.plan, self.state = rig, plan, state
        self.R_g = grasp_rotation(plan)
        # the palm for placement: palm vertices plus the thumb's metacarpal (thenar) vertices,
        # which the thumb's flexion cannot move out of the way
        J = rig.rest_joints
        thumb = rig.part == FINGERS.index("thumb")
        near_cmc = (np.linalg.norm(rig.rest_vertices - J[13], axis=1)
                    < np.linalg.norm(rig.rest_vertices - J[14], axis=1))
        self.palm_idx = np.flatnonzero((rig.part == len(FINGERS)) | (thumb & near_cmc))
        self.finger_idx = [np.flatnonzero(rig.part == i) for i in range(len(FINGERS))]
        E_c = contact_modulus(state.obj.material)
        alpha = object_share(state.obj.material)
        # target overlap per finger from its target force (Hertz), with the skin's share capped
        u = np.array([hertz_depth(F, E_c, C.FINGER_RADIUS_M) for F in plan.force])
        # rigid: the skin takes all the overlap (<= the skin target); soft: the skin saturates
        # (deform.SKIN_SAT_M) and the object takes the rest, up to 15 mm
        self.u_max = np.minimum(u, C.SKIN_TARGET_M if alpha == 0 else 0.015)
        self.palm_press = min(plan.palm_press, C.SKIN_TARGET_M * (0.7 if alpha == 0 else 2.0))
        self.centre = np.array([0.0, 0.0, plan.height])

    def pose(self, R: np.ndarray, s: np.ndarray) -> np.ndarray:
        return np.concatenate([matrix_to_axis_angle(R),
                               self.rig.finger_pose(s, self.plan.base_pose, self.plan.joint_gain)])

    def posed(self, R, s, trans):
        out = self.rig.forward(self.pose(R, s)[None], np.asarray(trans)[None])
        return {k: v[0] for k, v in out.items()}

    def wrist(self, R, lam: float, offset: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Translation putting the palm centre at centre + lam d + offset."""
        palm_c = R @ self.rig.palm_centre_rest      # the model rotates about the wrist (origin)
        return self.centre + lam * self.plan.approach_dir + offset - palm_c

    def _palm_taxels(self):
        if not hasattr(self, "_pt"):
            from drivers.glove_layout import default_layout

            lay = default_layout()
            self._pt = np.array([lay.region_names[r].startswith("palm") for r in lay.region])
        return self._pt

    def solve_palm(self, q: C.MeshQuery, R, s, target: float, offset=np.zeros(3),
                   whole_hand: bool = False) -> float:
        """lam such that the palm's (``whole_hand``: every vertex's) max signed overlap with the
        reference equals ``target``."""
        d = self.plan.approach_dir
        tr0 = self.wrist(R, 0.0, offset, s)
        V = self.posed(R, s, tr0)["vertices"]
        V = V[::3] if whole_hand else V[self.palm_idx[::3]]
        lo, hi = 0.0, 0.3
        for _ in range(11):
            mid = 0.5 * (lo + hi)
            f = q.depth(V + mid * d, outside=True).max()
            if f > target:
                lo = mid
            else:
                hi = mid
        return hi

    def solve_fingers(self, q: C.MeshQuery, R, trans, target: np.ndarray, floor: np.ndarray,
                      hi_free: float = 0.85, grid: int = 8, rounds: int = 3
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Largest flexion s <= 1 per finger whose max overlap stays below ``target`` (5,).
        Fingers that reach s = 1 without touching get ``hi_free``. Returns (s, touching).

        Batched grid refinement: each round poses ``grid`` hands at once (finger i of hand k at
        its k-th candidate) and narrows each finger's bracket to one grid cell, so the result
        is within 1 / (grid - 1)^rounds of the crossing, always on the safe side. ``floor`` is
        unused for touching fingers (kept for the call signature)."""
        n = len(FINGERS)
        base = self.pose(R, np.zeros(n))

        def overlaps(S):                      # S (B, 5) -> (B, 5) max overlap per finger
            poses = np.repeat(base[None], len(S), 0)
            for k in range(len(S)):
                poses[k, 3:] = self.rig.finger_pose(S[k], self.plan.base_pose, self.plan.joint_gain)
            V = self.rig.forward(poses, np.repeat(np.asarray(trans)[None], len(S), 0))["vertices"]
            dep = q.depth(V)
            return np.stack([dep[:, ix].max(1) for ix in self.finger_idx], 1)

        lo, hi = np.zeros(n), np.ones(n)
        touching = np.ones(n, bool)
        for r in range(rounds):
            S = lo[None] + (hi - lo)[None] * np.linspace(0.0, 1.0, grid)[:, None]
            above = overlaps(S) >= target[None]
            for i in range(n):
                if above[:, i].any():
                    k = int(np.argmax(above[:, i]))
                    lo[i], hi[i] = S[max(k - 1, 0), i], S[k, i]
                    if k == 0:
                        lo[i] = S[0, i] if r else 0.0
                elif r == 0:
                    touching[i] = False
                    lo[i] = hi[i] = 1.0
                else:
                    lo[i] = hi[i] = S[-1, i]
        lo = np.where(touching, lo, np.maximum(lo, floor))
        s = np.where(touching, lo, hi_free)
        return s, touching


def simulate_sequence(obj: SimObject, rig: HandRig, rng: np.random.Generator, n_frames: int,
                      plan: GraspPlan | None = None, protocol: str = "hot",
                      sensor: SensorConfig = SensorConfig(), grasp: str = "rich"
                      ) -> tuple[GraspPlan, list[FrameGT]]:
    """Simulate one grasp of ``obj``. Returns the plan and the per-frame ground truth.

    ``protocol``: the phase layout of a drawn plan (recon.sim.grasp.PROTOCOLS); ``sensor``: the
    tactile sensor model (``recon.sim.sensor``; ``IDEAL`` = the original output bit for bit, with
    ``grasp="simple"``); ``grasp``: "rich" (synergies, per-joint noise, passive fingers;
    ``grasp.enrich_plan``) or "simple" (every finger flexes until contact)."""
    if grasp not in GRASPS:
        raise ValueError(f"--grasp must be one of {', '.join(GRASPS)}, got {grasp!r}")
    if plan is None:
        plan = make_plan(obj, rng, n_frames, protocol)
        if grasp == "rich":
            enrich_plan(plan, rng)
    anchors, margin, glove = rig.anchors, 0.0, None
    if not sensor.ideal:
        # the glove of this sequence: drawn after the plan, so the grasp is the same for every
        # sensor model with the same rng
        from drivers.glove_layout import default_layout

        from . import sensor as S

        lay = default_layout()
        groups = S.region_groups(lay)
        glove = S.draw_glove(sensor, rng, lay.n_taxels)
        where = S.misregister(rig.rest_taxels, groups, glove.offsets, glove.twists)
        anchors = S.skin_anchors(rig.rest_vertices, where, rig.anchors.shape[1], rig.tree)
        glove.extra["rest_positions"] = where
        margin = S.standoff(sensor, groups)
    state = ObjectState(obj)
    solver = HandSolver(rig, plan, state)
    d = plan.approach_dir
    faces = obj.faces
    s_open = plan.s_open
    q0 = C.MeshQuery(state.reference, faces)
    # grasp position: the open hand (thumb base included) a gap away from the object
    lam_g = solver.solve_palm(q0, solver.R_g, s_open, -plan.gap, whole_hand=True)
    s_contact = None
    lam_press = None
    held = None       # (R, trans, s) frozen during hold
    s_last = s_open.copy()
    frames: list[FrameGT] = []
    for t in range(n_frames):
        phase, p = plan.phase(t)
        q = q0              # the reference surface is the rest shape (deform.ObjectState.reference)
        lift = 0.0
        if phase == "approach":
            e = 1.0 - _ease(p)
            R = axis_angle_to_matrix(plan.perturb_rot * e) @ solver.R_g
            offset = plan.perturb_pos * e
            trans = solver.wrist(R, lam_g + plan.far * e, offset, s_open)
            s = s_open
        elif phase == "close":
            R = solver.R_g
            trans = solver.wrist(R, lam_g, np.zeros(3), s_open)
            if s_contact is None:   # the reference (rest shape) does not change: solve once
                s_touch, touching = solver.solve_fingers(q, R, trans, np.full(5, 3e-4), s_open)
                s_contact = np.where(touching, s_touch, 0.85)
                if plan.active is not None:
                    # passive fingers stop short of the object
                    hov = s_open + plan.hover * (s_contact - s_open)
                    s_contact = np.where(plan.active, s_contact, hov)
            s = s_open.copy()
            for k, fi in enumerate(plan.close_order):
                start = 0.6 * k / 5
                ramp = s_open[fi] + (1.0 - s_open[fi]) * _ease((p - start) / 0.4)
                s[fi] = min(ramp, s_contact[fi])
        elif phase == "squeeze":
            R = solver.R_g
            e = _ease(p)
            if lam_press is None:   # reference = rest shape: solve once
                lam_press = solver.solve_palm(q, R, s_last, solver.palm_press)
            lam = lam_g + e * (lam_press - lam_g)
            trans = solver.wrist(R, lam, np.zeros(3), s_last)
            floor = s_contact if s_contact is not None else s_open
            s, _ = solver.solve_fingers(q, R, trans, np.maximum(e * solver.u_max, 3e-4), floor)
            if plan.active is not None and s_contact is not None:
                # passive fingers keep hovering (never deeper than the solver allows)
                s = np.where(plan.active, s, np.minimum(s, s_contact))
        elif phase == "hold":
            if held is None:
                held = (R, trans, s_last.copy())
            R, trans, s = held
            lift = plan.lift * _ease(p)
        else:  # release
            if held is None:
                held = (R, trans, s_last.copy())
            R, trans0, s_h = held
            lift = plan.lift * (1.0 - _ease(2 * p))
            s = s_h + (s_open - s_h) * _ease(min(1.0, 1.6 * p))
            trans = trans0 + 0.04 * _ease(max(0.0, 2 * p - 0.6)) * d
        s_last = np.asarray(s, dtype=np.float64).copy()
        out = solver.posed(R, s, trans)
        V = out["vertices"]
        # contact mechanics against the reference surface, then deformation and fix-up
        contacts = C.overlaps(q, V, rig.radii)
        state.update(contacts)
        pen = C.resolve(state, faces, V)
        if pen > C.SKIN_TOL_M:       # rigid: back the whole hand off along the approach
            for _ in range(4):
                trans = trans + (pen - C.SKIN_TARGET_M) * d
                out = solver.posed(R, s, trans)
                V = out["vertices"]
                pen = max(C.MeshQuery(state.vertices, faces).depth(V).max(), 0.0)
                if pen <= C.SKIN_TOL_M:
                    break
            if phase == "hold":
                held = (R, trans, s)
        q_now = C.MeshQuery(state.vertices, faces) if state.deformable else q
        pressure = C.taxel_pressures(state, q, V, anchors, rig.radii, q_now, extra_margin=margin)
        hot = pressure / C.HOT_PRESSURE_REF_PA
        if sensor.ideal:
            meas = hot * (1.0 + FORCE_NOISE * rng.normal(size=hot.shape))
            meas = np.where(meas > FORCE_THRESHOLD, meas, 0.0)
        else:
            meas = None        # the realistic sensor sees the whole sequence (lag, hysteresis)
        lift_v = np.array([0.0, 0.0, lift])
        frames.append(FrameGT(
            pose=solver.pose(R, s), trans=trans + lift_v, hand_vertices=V + lift_v,
            joints=out["joints"] + lift_v, taxels=out["taxels"] + lift_v,
            obj_vertices=state.vertices + lift_v, obj_translation=lift_v, pressure=pressure,
            force_gt=hot, force=meas, penetration=pen, phase=phase))
    if glove is not None:
        from drivers.glove_layout import default_layout

        from .sensor import measure

        force, raw = measure(np.stack([f.force_gt for f in frames]), glove, sensor, rng,
                             default_layout(), scale=FORCE_SCALE)
        for f, fo, r in zip(frames, force, raw):
            f.force, f.force_raw = fo, r
    return plan, frames


def raw_counts(force_hot_cells: np.ndarray, rng: np.random.Generator, calibration=None) -> np.ndarray:
    """(24, 48) HOT-unit forces -> raw ADC counts (uint16) through the inverse calibration, with
    Gaussian ADC noise (``ADC_NOISE`` counts) on every cell."""
    from drivers.glove_convert import default_calibration

    cal = calibration or default_calibration()
    raw = cal.raw_from_force(force_hot_cells * FORCE_SCALE).astype(np.float64)
    raw = np.rint(raw + ADC_NOISE * rng.normal(size=raw.shape))
    return np.clip(raw, 0, 4095).astype(np.uint16)
