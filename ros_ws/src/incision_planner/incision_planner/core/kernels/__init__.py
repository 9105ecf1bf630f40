"""Compiled (numba) kernels of the fast rollout engine; the Python API and the method are in :mod:`..fast`.

Everything here works on plain float64 arrays in the robot base frame {0} (metres, radians, seconds). One
module per part, and this facade for the engine:

* :mod:`.kinematics`: forward kinematics of the serial chain (arm + tool joints) from the joint placements of
  the Pinocchio model, and the geometric Jacobian columns ``[z_i x (p - o_i); z_i]``;
* :mod:`.admittance`: ``eval_step``, one evaluation of the admittance model (eqs 7-15) with analytic time
  derivatives (on :mod:`.algebra`'s small decompositions);
* :mod:`.isotropy`: kappa(J_e) of eq 24, warm-started;
* :mod:`.bvh` and :mod:`.repulsion`: a bounding-volume hierarchy over the forbidden cloud and the culled
  repulsion of eqs 18-21;
* :mod:`.rollout`: the whole per-step loop of one candidate, in the order of the reference rollout;
* :mod:`.workspace`: the preallocated work arrays; :mod:`.options`: status codes, info layout, compiler
  options; :mod:`.cache`: one numba cache keyed on this whole folder.

Joint vector layout as in the reference: ``q = [q_k (n arm joints), q_a (m tool joints)]``.
"""

from __future__ import annotations

from .admittance import eval_step
from .bvh import build_bvh, bvh_nearest, bvh_range
from .isotropy import EXT_ROWS, isotropy_warm
from .kinematics import kinematics
from .options import (
    I_BREAK_RCM,
    I_BREAK_TIP,
    I_DONE,
    I_FALLBACK,
    I_MAX_ORIENT,
    I_MAX_RCM,
    I_MAX_TIP,
    I_MIN_DIST,
    I_MIN_LINK,
    I_REFRESHES,
    I_STATUS,
    I_VISITS,
    INFO_SIZE,
    ST_FEASIBLE,
    ST_NONFINITE,
    ST_PENETRATION,
    ST_SINGULAR,
    ST_TRACKING,
)
from .repulsion import exact_min_distance, pressure_sum, repulse
from .rollout import SPECIALISED_SHAPES, generic_rollout, repulse_sequence, rollout, rollout_for
from .workspace import make_rollout_workspace, make_workspace, reset_workspace

__all__ = [
    "EXT_ROWS", "INFO_SIZE", "I_BREAK_RCM", "I_BREAK_TIP", "I_DONE", "I_FALLBACK", "I_MAX_ORIENT", "I_MAX_RCM",
    "I_MAX_TIP", "I_MIN_DIST", "I_MIN_LINK", "I_REFRESHES", "I_STATUS", "I_VISITS", "SPECIALISED_SHAPES",
    "ST_FEASIBLE", "ST_NONFINITE", "ST_PENETRATION", "ST_SINGULAR", "ST_TRACKING", "build_bvh", "bvh_nearest",
    "bvh_range", "eval_step", "exact_min_distance", "generic_rollout", "isotropy_warm", "kinematics",
    "make_rollout_workspace", "make_workspace", "pressure_sum", "repulse", "repulse_sequence", "reset_workspace",
    "rollout", "rollout_for",
]
