"""Calibration: raw streams -> the quantities the reconstruction needs (docs/calibration-format.md).

The maths (arrays in, results out):
    calib.tare        per-taxel zero-load baseline + dead/stuck/noisy taxel mask
    calib.force_fit   force curves (A, b, k, d) per block or per taxel from known loads
    calib.drift       per-region slow baseline tracker (enabled per session)
    calib.layout      region forces M_j from raw frames (binding to the hand: recon.hand.taxels)
    calib.extrinsics  camera -> world from a ChArUco/checkerboard or a table-plane fit
    calib.time_sync   glove <-> camera time offset (+ drift) from tap/press events
    calib.files       versioned extrinsics and time-offset files (the glove calibration file
                      is drivers.glove_convert.GloveCalibration)

The procedures (one config dataclass each, the same for the CLI and the GUI):
    calib.tare_job        TareJob -> run_tare: rest frames -> a calibration file
    calib.force_job       ForceJob -> run_force: the load plan -> fitted curves
    calib.extrinsics_job  ExtrinsicsJob -> run_extrinsics: camera / image / points -> extrinsics
    calib.jobs            checks the job configs share (output paths, base calibration)
    calib.devices         the devices a job opens (the one place they are built)
    calib.bench           a virtual calibration bench (virtual glove + automatic operator)
Procedures that read or write a session file (tare from a session, time sync, storing
extrinsics) are ``sessions.calibrate``'s: calib never imports sessions.

Submodules import their heavy dependencies (scipy, cv2, open3d) inside functions.
"""
