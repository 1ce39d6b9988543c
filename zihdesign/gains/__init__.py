"""Gain selection: k for Section IV (discrete time) and Lemma 1, and the ESO gains l.

* Section IV: the eigenvalues of A~ in (132) must be real, distinct and inside the unit
  circle (:func:`validate_discrete_k`, :func:`choose_discrete_k`).
* Lemma 1: ``s^(r-1) + k_{r-1} s^(r-2) + ... + k_1`` must be Hurwitz
  (:func:`validate_hurwitz_k`, :func:`choose_hurwitz_k`).
* ESO (10): E in (34) must be Hurwitz (:func:`validate_eso_gains`,
  :func:`choose_eso_gains`, :func:`eso_matrix`).

See ``docs/gains.md``.
"""

from zihdesign.gains._ch import ch_of_box, ch_of_states, sup_abs_linear_over_box
from zihdesign.gains._common import SEPARATION_TOL, UNIT_CIRCLE_MARGIN
from zihdesign.gains._continuous import (
    DEFAULT_HURWITZ_POLE,
    HURWITZ_MARGIN,
    choose_eso_gains,
    choose_hurwitz_k,
    eso_matrix,
    validate_eso_gains,
    validate_hurwitz_k,
)
from zihdesign.gains._discrete import (
    DEFAULT_P_MAX,
    DEFAULT_S_MIN,
    choose_discrete_k,
    default_discrete_poles,
    validate_discrete_k,
)
from zihdesign.gains._result import GainChoice

__all__ = [
    "DEFAULT_HURWITZ_POLE",
    "DEFAULT_P_MAX",
    "DEFAULT_S_MIN",
    "HURWITZ_MARGIN",
    "SEPARATION_TOL",
    "UNIT_CIRCLE_MARGIN",
    "GainChoice",
    "ch_of_box",
    "ch_of_states",
    "choose_discrete_k",
    "choose_eso_gains",
    "choose_hurwitz_k",
    "default_discrete_poles",
    "eso_matrix",
    "sup_abs_linear_over_box",
    "validate_discrete_k",
    "validate_eso_gains",
    "validate_hurwitz_k",
]
