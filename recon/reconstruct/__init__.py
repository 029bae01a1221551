"""Offline and near-live reconstruction of sessions (issue 18; docs/reconstruction-format.md).

    from recon.reconstruct import ReconstructConfig, reconstruct_session, Reconstructor
    summary = reconstruct_session("S.h5", config=ReconstructConfig(refine="tactile"))
    # -> S.recon.h5 beside the session; read it with sessions.reconstruction.open_reconstruction

One module per stage: ``config`` (ReconstructConfig), ``frames`` (the session's synchronised
pairs in metres), ``pipeline`` (network + refinement + writing, one session), ``batch``
(many sessions, in-process or on a Ray cluster), ``export`` (meshes, glTF, parameters, HOT).
"""
from __future__ import annotations

from sessions.reconstruction import result_path

from .config import REFINE_MODES, ReconstructConfig
from .pipeline import (REMEDIES, FrameResult, Model, ReconstructSummary, Reconstructor, advice,
                       load_model, reconstruct_session)

__all__ = ["REFINE_MODES", "REMEDIES", "ReconstructConfig", "FrameResult", "Model",
           "ReconstructSummary", "Reconstructor", "advice", "load_model", "reconstruct_session",
           "result_path"]
