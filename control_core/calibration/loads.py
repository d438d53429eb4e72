"""The static link forces an identification uses, from the logged link lengths (docs/SPEC.md
section 12b, "The forces the fit uses").

A run's log holds the static force f of each link at the pose the loop *estimated* on-line. With
the orientation from the gyros (the paper's mode) that pose drifts with the gyros' bias (a
fraction of a degree per second, section 19), and so does f: over a 150 s excitation the drift
reaches degrees, which moves f by tens of kgf, as much as the loadings vary it — the fit then
reads the drift as supply pressure and friction. The LVDTs are absolute: the pose solved from
the logged lengths by forward kinematics (eq. (7), warm-started from the previous sample) and
the static forces of eq. (31) there, with the payload the run carried, are the forces the link
model sees, whatever the loop's orientation mode. Pure: numpy only.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..config import Config
from ..errors import ControlCoreError
from ..model.geometry import Geometry, StaticsModel
from ..model.kinematics import forward_kinematics
from ..model.statics import Payload, static_forces_batch
from .identify import RunLog

__all__ = ["forces_from_lengths"]

#: Convergence of the forward kinematics on the lengths, cm (far below the LVDT's resolution).
FK_TOL_CM = 1e-6


def forces_from_lengths(cfg: Config, geom: Geometry, payload: Payload | None, log: RunLog) -> RunLog:
    """`log` with f (N, 6) kgf replaced by the static forces (31) at the poses the logged link
    lengths ξ (N, 6) cm give by forward kinematics, with `payload` (None: the bare platform). A
    sample whose lengths FK cannot solve (a corrupt row) keeps the pose of the sample before it.
    """
    lengths = np.asarray(log.xi, dtype=float) + cfg.links.retracted_length_cm
    poses = np.empty((len(lengths), 6))
    guess = None
    for k, row in enumerate(lengths):
        try:
            guess = forward_kinematics(geom, row, guess, tol=FK_TOL_CM).pose
        except (ControlCoreError, ValueError, np.linalg.LinAlgError):
            if guess is None:
                guess = np.array(cfg.motion.neutral_pose, dtype=float)
                guess[3:] = np.radians(guess[3:])
        poses[k] = guess
    f = static_forces_batch(StaticsModel.build(cfg, geom, payload or Payload()), poses).f_p
    bad = ~np.all(np.isfinite(f), axis=1)
    if bad.any():                    # a singular pose: the logged force there
        f[bad] = np.asarray(log.f, dtype=float)[bad]
    return replace(log, f=f)
