"""Imported first by the fork server of the reconstruction jobs (``recon_worker.context``):
lowers the server's OS priority (and so that of every job forked from it) by ``CHILD_NICE``
before the server imports torch and the pipeline, so neither that import nor any job competes
with the recorder's threads or the app for a CPU."""
from __future__ import annotations

import os

CHILD_NICE = 10

os.nice(CHILD_NICE)
